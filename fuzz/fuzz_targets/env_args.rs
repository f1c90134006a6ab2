//! Fuzz target `env_args`: see `coopmerge::fuzz::env_args` for what it feeds and checks.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| coopmerge::fuzz::env_args(data));
