#![no_main]
// Body in gravcal_host::fuzz_entry::imu_csv (shared with the stable corpus replay test).
libfuzzer_sys::fuzz_target!(|data: &[u8]| gravcal_host::fuzz_entry::imu_csv(data));
