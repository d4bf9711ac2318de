//! Any byte stream, pushed in any chunking, never panics the lock-in reply framing or the
//! reply parsers, and every number list they accept prints back to the same values.
#![no_main]

use drivers::lockin::{
    parse_identity, parse_integer, parse_numbers, parse_snapshot, parse_status, take_reply, Model,
};
use libfuzzer_sys::fuzz_target;

fn parse_all(reply: &str) {
    if let Ok(values) = parse_numbers(reply) {
        let printed: Vec<String> = values.iter().map(|v| format!("{v:e}")).collect();
        let again = parse_numbers(&printed.join(",")).expect("printed numbers parse");
        assert_eq!(
            again.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            values.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
    }
    if let Ok((_, f)) = parse_snapshot(reply) {
        assert!(f >= 0.0 && f.is_finite());
    }
    if let Ok(v) = parse_integer(reply, 0xFFFF) {
        assert!(v <= 0xFFFF);
    }
    for model in [Model::Sr830, Model::Sr860] {
        if let Ok(status) = parse_status(model, reply) {
            assert!(status.bits <= model.status_max());
        }
    }
    let _ = parse_identity(reply);
}

fuzz_target!(|data: &[u8]| {
    let split = usize::from(data.first().copied().unwrap_or(1)).max(1);
    let mut buf = Vec::new();
    for chunk in data.chunks(split) {
        buf.extend_from_slice(chunk);
        loop {
            match take_reply(&mut buf) {
                Ok(Some(reply)) => parse_all(&reply),
                Ok(None) => break,
                Err(_) => {}
            }
        }
    }
    parse_all(&String::from_utf8_lossy(data));
});
