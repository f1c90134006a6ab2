//! Fuzz target `scene_json`: see `coopmerge::fuzz::scene_json` for what it feeds and checks.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| coopmerge::fuzz::scene_json(data));
