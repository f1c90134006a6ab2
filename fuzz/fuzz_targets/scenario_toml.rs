//! Fuzz target `scenario_toml`: see `coopmerge::fuzz::scenario_toml` for what it feeds and checks.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| coopmerge::fuzz::scenario_toml(data));
