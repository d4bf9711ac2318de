//! Any byte stream, pushed in any chunking, never panics the DAQ frame decoder, and every
//! frame it returns re-encodes to a frame that `check` accepts.
#![no_main]

use drivers::daq::frame::{self, Decoder, Frame};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let split = usize::from(data.first().copied().unwrap_or(1)).max(1);
    let mut decoder = Decoder::new();
    for chunk in data.chunks(split) {
        decoder.push(chunk);
        while let Some(f) = decoder.next_frame() {
            if let Frame::Samples(s) = f {
                let mut out = Vec::new();
                assert!(frame::encode_samples(&s, &mut out));
                assert_eq!(frame::check(&out), Ok(Some(out.len())));
            }
        }
    }
    let _ = frame::check(data);
});
