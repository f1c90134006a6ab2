//! Fuzz target `run_config`: see `coopmerge::fuzz::run_config` for what it feeds and checks.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| coopmerge::fuzz::run_config(data));
