//! Fuzz target `policy_file`: see `coopmerge::fuzz::policy_file` for what it feeds and checks.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| coopmerge::fuzz::policy_file(data));
