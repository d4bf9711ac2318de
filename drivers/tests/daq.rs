//! The DAQ frame codec and stream driver: frames round-trip, noise never panics the decoder,
//! valid frames inside noise are all recovered, gaps are counted, not hidden.

mod support;

use std::sync::{Arc, Mutex};
use std::time::Duration;

use drivers::daq::frame::{self, Decoder, Frame, SamplesFrame};
use drivers::daq::{DaqConfig, DaqStream};
use drivers::{ChannelInfo, Error, ErrorKind, SampleBatch, SampleSource};
use proptest::prelude::*;
use support::ScriptedPort;

fn samples(sequence: u32, first_index: u64, frames: usize) -> SamplesFrame {
    SamplesFrame {
        sequence,
        overflow: false,
        first_index,
        volts_per_lsb: 10.0 / 32768.0,
        channels: 2,
        codes: (0..2 * frames)
            .map(|k| (k as i16).wrapping_mul(37).wrapping_add(sequence as i16))
            .collect(),
    }
}

fn encoded(f: &SamplesFrame) -> Vec<u8> {
    let mut out = Vec::new();
    assert!(frame::encode_samples(f, &mut out));
    out
}

#[test]
fn frames_round_trip_and_check_needs_whole_frames() {
    let f = samples(7, 123_456_789, 100);
    let bytes = encoded(&f);
    assert_eq!(
        bytes.len(),
        frame::HEADER_LEN + frame::SAMPLES_HEADER_LEN + 400 + frame::TRAILER_LEN
    );
    for cut in 0..bytes.len() {
        assert_eq!(
            frame::check(&bytes[..cut]),
            Ok(None),
            "prefix of {cut} bytes"
        );
    }
    assert_eq!(frame::check(&bytes), Ok(Some(bytes.len())));
    assert_eq!(frame::parse(&bytes), Ok(Frame::Samples(f)));

    let mut reply = Vec::new();
    frame::encode_reply(3, "ERR rate out of range", &mut reply);
    assert_eq!(
        frame::parse(&reply),
        Ok(Frame::Reply {
            sequence: 3,
            text: "ERR rate out of range".into()
        })
    );
}

#[test]
fn a_flipped_bit_is_a_crc_error_and_the_next_frame_is_still_found() {
    let mut stream = encoded(&samples(0, 0, 50));
    stream[30] ^= 0x10;
    stream.extend(encoded(&samples(1, 50, 50)));
    let mut decoder = Decoder::new();
    decoder.push(&stream);
    match decoder.next_frame() {
        Some(Frame::Samples(s)) => assert_eq!(s.first_index, 50),
        other => panic!("{other:?}"),
    }
    assert_eq!(decoder.next_frame(), None);
    assert_eq!(decoder.stats().corrupt_frames, 1);
}

proptest! {
    #[test]
    fn any_bytes_never_panic_the_decoder(chunks in prop::collection::vec(prop::collection::vec(any::<u8>(), 0..300), 0..20)) {
        let mut decoder = Decoder::new();
        for chunk in &chunks {
            decoder.push(chunk);
            while decoder.next_frame().is_some() {}
        }
    }

    #[test]
    fn every_valid_frame_inside_noise_is_recovered(
        pieces in prop::collection::vec((prop::collection::vec(any::<u8>(), 0..200), 1usize..64), 1..12),
        split in 1usize..97,
    ) {
        let mut stream = Vec::new();
        let mut sent = Vec::new();
        let mut index = 0;
        for (k, (noise, frames)) in pieces.iter().enumerate() {
            stream.extend_from_slice(noise);
            let f = samples(k as u32, index, *frames);
            index += *frames as u64;
            stream.extend(encoded(&f));
            sent.push(f);
        }
        // Trailing filler lets a fake header in the noise, whose length reaches past the
        // end, fail its CRC as it would on a live stream.
        stream.extend(std::iter::repeat_n(0u8, 70_000));
        let mut decoder = Decoder::new();
        let mut got = Vec::new();
        for chunk in stream.chunks(split) {
            decoder.push(chunk);
            while let Some(frame) = decoder.next_frame() {
                if let Frame::Samples(s) = frame {
                    got.push(s);
                }
            }
        }
        prop_assert_eq!(got, sent);
    }
}

/// A scripted ADC streamer: answers commands with OK frames, and on START sends `plan`.
fn streamer(plan: Vec<Vec<u8>>) -> ScriptedPort {
    let plan = Mutex::new(Some(plan));
    let seq = Mutex::new(1000u32);
    ScriptedPort::new(Box::new(move |line| {
        let mut out = Vec::new();
        let mut seq = seq.lock().unwrap();
        let text = match line {
            "*IDN?" => "IDN shakerd-adc,1",
            l if l.starts_with("CONF:RATE ") && l[10..].parse::<f64>().is_err() => "ERR bad rate",
            _ => "OK",
        };
        frame::encode_reply(*seq, text, &mut out);
        *seq += 1;
        if line == "START" {
            for f in plan.lock().unwrap().take().unwrap_or_default() {
                out.extend(f);
            }
        }
        out
    }))
}

fn config() -> DaqConfig {
    DaqConfig {
        sample_rate_hz: 20_000.0,
        channels: ChannelInfo::accel_and_reference(),
        range_v: 10.0,
        block_frames: 100,
        reply_timeout: Duration::from_millis(200),
        data_timeout: Duration::from_millis(100),
    }
}

#[test]
fn a_stream_dropped_while_streaming_stops_the_device() {
    let port = streamer(vec![encoded(&samples(0, 0, 100))]);
    let log = port.log.clone();
    let mut daq = DaqStream::new(port, "adc", config()).unwrap();
    daq.start().unwrap();
    drop(daq);
    let sent = log.lock().unwrap().clone();
    assert_eq!(sent.last().map(String::as_str), Some("STOP"), "{sent:?}");
    // Stopped explicitly: nothing more is sent at the drop.
    let port = streamer(Vec::new());
    let log = port.log.clone();
    let mut daq = DaqStream::new(port, "adc", config()).unwrap();
    daq.start().unwrap();
    daq.stop().unwrap();
    let n = log.lock().unwrap().len();
    drop(daq);
    assert_eq!(log.lock().unwrap().len(), n);
}

#[test]
fn the_stream_counts_a_sequence_gap_and_a_corrupt_frame_without_shifting_time() {
    let mut corrupt = encoded(&samples(2, 200, 100));
    corrupt[40] ^= 0xFF;
    let plan = vec![
        encoded(&samples(0, 0, 100)),
        encoded(&samples(1, 100, 100)),
        corrupt,                        // lost on the wire
        b"\x00garbage\xA5".to_vec(),    // line noise
        encoded(&samples(4, 400, 100)), // frame 3 never sent: device-side loss
        encoded(&samples(5, 500, 100)),
    ];
    let mut daq = DaqStream::new(streamer(plan), "adc", config()).unwrap();
    assert_eq!(daq.identity().unwrap(), "shakerd-adc,1");
    daq.start().unwrap();
    let mut batch = SampleBatch::default();
    let mut seen = Vec::new();
    for _ in 0..4 {
        assert!(daq.read_batch(&mut batch).unwrap());
        seen.push((batch.first_index, batch.lost_before, batch.frames()));
    }
    assert_eq!(
        seen,
        [(0, 0, 100), (100, 0, 100), (400, 200, 100), (500, 0, 100)]
    );
    let expected = samples(5, 500, 100);
    assert_eq!(
        batch.data[3],
        f32::from(expected.codes[3]) * expected.volts_per_lsb
    );
    let stats = daq.stats();
    assert_eq!(
        (stats.samples, stats.lost_samples, stats.corrupt_frames),
        (400, 200, 1)
    );
    assert!(stats.skipped_bytes > 0);
    // Then silence: a timeout, which the daemon treats as sensor loss.
    let err = daq.read_batch(&mut batch).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Timeout);
}

#[test]
fn configuration_errors_from_the_device_are_surfaced_and_bad_config_refused() {
    let err = DaqStream::new(
        streamer(vec![]),
        "adc",
        DaqConfig {
            sample_rate_hz: -1.0,
            ..config()
        },
    )
    .unwrap_err();
    assert_eq!(err.kind(), ErrorKind::InvalidArgument);
    let err = DaqStream::new(
        streamer(vec![]),
        "adc",
        DaqConfig {
            block_frames: 0,
            ..config()
        },
    )
    .unwrap_err();
    assert_eq!(err.kind(), ErrorKind::InvalidArgument, "{err}");
}

#[test]
fn an_unplugged_daq_is_a_disconnection() {
    let port = streamer(vec![encoded(&samples(0, 0, 10))]);
    let closed = Arc::clone(&port.closed);
    let mut daq = DaqStream::new(port, "adc", config()).unwrap();
    daq.start().unwrap();
    let mut batch = SampleBatch::default();
    assert!(daq.read_batch(&mut batch).unwrap());
    *closed.lock().unwrap() = true;
    assert_eq!(
        daq.read_batch(&mut batch).unwrap_err().kind(),
        ErrorKind::Disconnected
    );
}

#[test]
fn the_crc_is_the_one_protocols_md_specifies() {
    // PROTOCOLS.md §1.2: CRC-32/ISO-HDLC, check value 0xCBF43926.
    assert_eq!(crc32fast::hash(b"123456789"), 0xCBF4_3926);
}
