#![no_main]
// Body in gravcal_nostd::fuzz_entry::blob (shared with the stable corpus replay test).
libfuzzer_sys::fuzz_target!(|data: &[u8]| gravcal_nostd::fuzz_entry::blob(data));
