//! Fuzz target `checkpoint`: see `coopmerge::fuzz::checkpoint` for what it feeds and checks.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| coopmerge::fuzz::checkpoint(data));
