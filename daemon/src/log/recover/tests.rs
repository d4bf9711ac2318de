//! `recover` on logs written by the `mcap` crate, cut and corrupted; what a prefix holds and
//! what the output holds are read with the `mcap` crate's own parser ([`holds`]).

use std::path::{Path, PathBuf};

use mcap::records::op;
use mcap::Compression;

use super::{recover, RecoverReport};
use crate::log::testlog::{chunk_at, holds, tmp_dir, top_level, write_log, Holds};

/// The messages of a good file, in order: (topic, sequence, log time, payload).
fn messages(buf: &[u8]) -> Vec<(String, u32, u64, Vec<u8>)> {
    mcap::MessageStream::new(buf)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            (
                m.channel.topic.clone(),
                m.sequence,
                m.log_time,
                m.data.into_owned(),
            )
        })
        .collect()
}

/// Recover `bytes` (written to `dir/name`) into `dir/name.out`: the report and the output.
fn recover_bytes(dir: &Path, name: &str, bytes: &[u8]) -> (RecoverReport, Vec<u8>) {
    let input = dir.join(name);
    let output: PathBuf = dir.join(format!("{name}.out"));
    std::fs::write(&input, bytes).unwrap();
    let report = recover(&input, &output).unwrap_or_else(|e| panic!("{name}: {e:#}"));
    let out = std::fs::read(&output).unwrap();
    std::fs::remove_file(&input).unwrap();
    std::fs::remove_file(&output).unwrap();
    (report, out)
}

/// The report says what the output holds, and that is `want`; the output is a valid file
/// with the first messages of `full`, in order.
fn check(label: &str, report: &RecoverReport, out: &[u8], want: &Holds, full: &[u8]) {
    assert_eq!(report.per_topic, want.per_topic, "{label}");
    assert_eq!(report.messages, want.messages(), "{label}");
    assert_eq!(
        (report.metadata, report.attachments),
        (want.metadata, want.attachments),
        "{label}"
    );
    let written = holds(out, out.len());
    assert_eq!(written.per_topic, want.per_topic, "{label}: output");
    assert_eq!(
        (written.metadata, written.attachments),
        (want.metadata, want.attachments),
        "{label}: output"
    );
    let got = messages(out);
    let all = messages(full);
    assert_eq!(got[..], all[..got.len()], "{label}: output messages");
}

#[test]
fn a_complete_file_recovers_completely() {
    let dir = tmp_dir("recover-complete");
    let full = write_log(300, 512, Some(Compression::Zstd));
    let (report, out) = recover_bytes(&dir, "good.mcap", &full);
    assert!(
        report.clean_end && report.stopped_by.is_none(),
        "{report:?}"
    );
    check("complete", &report, &out, &holds(&full, full.len()), &full);
}

#[test]
fn a_file_cut_at_many_offsets_recovers_every_complete_chunk() {
    let dir = tmp_dir("recover-cuts");
    let full = write_log(300, 512, Some(Compression::Zstd));
    let records = top_level(&full);
    let summary = records.iter().find(|r| r.1 == op::DATA_END).unwrap().0;
    // Around every record boundary, inside every record, and every 97th byte.
    let mut cuts: Vec<usize> = records
        .iter()
        .flat_map(|&(off, _, len)| [off - 1, off, off + 1, off + 9, off + len / 2])
        .chain((8..full.len()).step_by(97))
        .filter(|&c| c >= 8 && c < full.len())
        .collect();
    cuts.sort_unstable();
    cuts.dedup();
    assert!(cuts.len() > 150, "{} cuts", cuts.len());
    for cut in cuts {
        let label = format!("cut at {cut} of {}", full.len());
        let (report, out) = recover_bytes(&dir, "cut.mcap", &full[..cut]);
        assert!(!report.clean_end, "{label}");
        let stopped = report
            .stopped_by
            .as_deref()
            .unwrap_or_else(|| panic!("{label}"));
        let want = if cut <= summary {
            let want = holds(&full, cut);
            // Where the readable part ends, and how many bytes the file has.
            assert!(
                stopped.contains(&format!("byte {} ", want.end))
                    && stopped.contains(&cut.to_string()),
                "{label}: {stopped}"
            );
            want
        } else {
            holds(&full, full.len())
        };
        check(&label, &report, &out, &want, &full);
    }
}

#[test]
fn a_chunk_declaring_a_terabyte_stops_the_recovery_at_its_offset() {
    let dir = tmp_dir("recover-terabyte");
    let full = write_log(300, 512, Some(Compression::Zstd));
    let at = chunk_at(&full, 2);
    let mut buf = full.clone();
    // Record header (9), start and end times (16), then the uncompressed size.
    buf[at + 25..at + 33].copy_from_slice(&(1u64 << 40).to_le_bytes());
    let (report, out) = recover_bytes(&dir, "huge.mcap", &buf);
    let stopped = report.stopped_by.clone().unwrap();
    assert!(
        stopped.contains(&format!("malformed chunk #2 (chunk record) at byte {at}"))
            && stopped.contains("1099511627776"),
        "{stopped}"
    );
    assert!(!report.clean_end);
    check("terabyte", &report, &out, &holds(&full, at), &full);
}

#[test]
fn a_record_length_of_u64_max_is_a_cut_at_its_offset() {
    // What a writer killed inside a chunk leaves: the placeholder length, the rest present.
    let dir = tmp_dir("recover-u64-max");
    let full = write_log(300, 512, Some(Compression::Zstd));
    let at = chunk_at(&full, 3);
    let mut buf = full.clone();
    buf[at + 1..at + 9].copy_from_slice(&u64::MAX.to_le_bytes());
    let (report, out) = recover_bytes(&dir, "killed.mcap", &buf);
    let stopped = report.stopped_by.clone().unwrap();
    assert!(
        stopped.starts_with(&format!(
            "cut at byte {at} of {} inside a chunk record whose length was never written",
            buf.len()
        )),
        "{stopped}"
    );
    check("u64::MAX", &report, &out, &holds(&full, at), &full);
}

#[test]
fn an_existing_output_is_not_overwritten() {
    let dir = tmp_dir("recover-exists");
    let input = dir.join("in.mcap");
    std::fs::write(&input, write_log(30, 512, None)).unwrap();
    let output = dir.join("in.recovered.mcap");
    std::fs::write(&output, b"precious").unwrap();
    let e = format!("{:#}", recover(&input, &output).unwrap_err());
    assert!(e.contains("in.recovered.mcap exists"), "{e}");
    assert_eq!(std::fs::read(&output).unwrap(), b"precious");
}

#[test]
fn the_input_is_not_its_own_output() {
    let dir = tmp_dir("recover-itself");
    let input = dir.join("in.mcap");
    let bytes = write_log(30, 512, None);
    std::fs::write(&input, &bytes[..bytes.len() - 100]).unwrap();
    for output in [input.clone(), dir.join(".").join("in.mcap")] {
        let e = format!("{:#}", recover(&input, &output).unwrap_err());
        assert!(e.contains("into itself"), "{e}");
        assert_eq!(std::fs::read(&input).unwrap(), bytes[..bytes.len() - 100]);
    }
}

#[test]
fn an_input_that_is_not_mcap_is_an_error_and_leaves_no_output() {
    let dir = tmp_dir("recover-garbage");
    let input = dir.join("garbage.mcap");
    std::fs::write(&input, b"not an mcap file at all").unwrap();
    let output = dir.join("out.mcap");
    let e = format!("{:#}", recover(&input, &output).unwrap_err());
    assert!(e.contains("garbage.mcap: not an MCAP file"), "{e}");
    assert!(!output.exists());
}
