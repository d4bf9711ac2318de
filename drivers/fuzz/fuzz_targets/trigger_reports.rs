//! Any line never panics the trigger-box report parser.
#![no_main]

use drivers::trigger_box::parse_report;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(line) = std::str::from_utf8(data) {
        let _ = parse_report(line);
    }
});
