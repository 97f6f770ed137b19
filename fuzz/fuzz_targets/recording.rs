#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| hexapod_fuzzing::targets::recording(data));
