//! The streaming [`read_log`] against the reader it replaced ([`batch`]: each file read whole
//! and sorted), on random logs: several files that overlap in time, chunked or not,
//! compressed or not, cut or whole, their messages written out of log-time order by a little
//! (as the recorder's `/samples`) or, in some logs, by more than a chunk spans.

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use mcap::records::MessageHeader;
use mcap::WriteOptions;
use proptest::prelude::*;

use super::*;

mod batch;

fn msg(t: u64, seq: u32) -> LogMessage {
    LogMessage {
        channel: 0,
        sequence: seq,
        log_time: t,
        publish_time: t,
        data: Vec::new(),
    }
}

#[test]
fn merge_is_stable_and_sorted() {
    let a = vec![msg(1, 0), msg(3, 1), msg(3, 2), msg(7, 3)];
    let b = vec![msg(0, 10), msg(3, 11), msg(8, 12)];
    let m: Vec<(u64, u32)> = merge(a, b)
        .iter()
        .map(|m| (m.log_time, m.sequence))
        .collect();
    assert_eq!(
        m,
        vec![(0, 10), (1, 0), (3, 1), (3, 2), (3, 11), (7, 3), (8, 12)]
    );
    let mut pending: VecDeque<LogMessage> = [msg(1, 0), msg(3, 1), msg(5, 2)].into();
    merge_into(&mut pending, vec![msg(3, 10), msg(4, 11), msg(9, 12)]);
    let m: Vec<(u64, u32)> = pending.iter().map(|m| (m.log_time, m.sequence)).collect();
    assert_eq!(m, vec![(1, 0), (3, 1), (3, 10), (4, 11), (5, 2), (9, 12)]);
}

const TOPICS: [&str; 3] = ["/a", "/b", "/c"];

/// Log time of 0 ms: 1000 s.
const BASE_NS: u64 = 1_000_000_000_000;

/// One file to write.
#[derive(Debug, Clone)]
struct FileSpec {
    /// (topic index, log time in ms after [`BASE_NS`]), in write order.
    messages: Vec<(usize, u64)>,
    /// Chunk size, bytes; `None`: no chunks (top-level messages).
    chunk: Option<u64>,
    /// zstd chunks.
    zstd: bool,
    /// Bytes kept, per mille: below 1000 the file is cut there.
    keep_permille: u32,
}

/// A file of random messages, generated as a clock that advances by 0–3 ms per message
/// (equal log times are common) with some messages stamped up to `lag` ms before it.
#[derive(Debug, Clone)]
struct FileGen {
    /// (topic, clock step in ms, lag in ms, whether it lags).
    steps: Vec<(usize, u64, u64, bool)>,
    /// The file starts this many ms before the previous one's clock ended.
    overlap: u64,
    chunk: Option<u64>,
    zstd: bool,
    keep_permille: u32,
}

fn file_gen() -> impl Strategy<Value = FileGen> {
    (
        prop::collection::vec(
            (0..3usize, 0..=3u64, 0..=6u64, prop::bool::weighted(0.2)),
            0..150,
        ),
        0..=8u64,
        prop_oneof![4 => (400..3000u64).prop_map(Some), 1 => Just(None)],
        any::<bool>(),
        prop_oneof![3 => Just(1000u32), 1 => 50..1000u32],
    )
        .prop_map(|(steps, overlap, chunk, zstd, keep_permille)| FileGen {
            steps,
            overlap,
            chunk,
            zstd,
            keep_permille,
        })
}

/// The files' specs; `wild` stretches the lags far beyond a chunk.
fn specs(gens: &[FileGen], wild: bool) -> Vec<FileSpec> {
    let mut clock = 10_000u64;
    gens.iter()
        .map(|g| {
            clock = clock.saturating_sub(g.overlap);
            let messages = g
                .steps
                .iter()
                .map(|&(topic, step, lag, lags)| {
                    clock += step;
                    let lag = match (lags, wild) {
                        (false, _) => 0,
                        (true, false) => lag,
                        (true, true) => lag * 150,
                    };
                    (topic, clock - lag)
                })
                .collect();
            FileSpec {
                messages,
                chunk: g.chunk,
                zstd: g.zstd,
                keep_permille: g.keep_permille,
            }
        })
        .collect()
}

fn write_file(path: &Path, index: usize, spec: &FileSpec) {
    let mut w = WriteOptions::new()
        .compression(spec.zstd.then_some(mcap::Compression::Zstd))
        .use_chunks(spec.chunk.is_some())
        .chunk_size(spec.chunk)
        .create(Cursor::new(Vec::new()))
        .unwrap();
    let schema = w.add_schema("test.S", "jsonschema", b"{}").unwrap();
    let none = BTreeMap::new();
    let ids: Vec<u16> = TOPICS
        .iter()
        .enumerate()
        .map(|(k, t)| {
            let s = if k == 1 { 0 } else { schema };
            w.add_channel(s, t, "json", &none).unwrap()
        })
        .collect();
    for (i, &(topic, t_ms)) in spec.messages.iter().enumerate() {
        let log_time = BASE_NS + t_ms * 1_000_000;
        let header = MessageHeader {
            channel_id: ids[topic],
            sequence: i as u32,
            log_time,
            publish_time: log_time + index as u64,
        };
        let payload = format!("{{\"file\":{index},\"i\":{i}}}");
        w.write_to_known_channel(&header, payload.as_bytes())
            .unwrap();
    }
    w.finish().unwrap();
    let mut buf = w.into_inner().into_inner();
    if spec.keep_permille < 1000 {
        let keep = (buf.len() as u64 * u64::from(spec.keep_permille) / 1000) as usize;
        buf.truncate(keep.max(8));
    }
    std::fs::write(path, buf).unwrap();
}

/// A fresh directory for one case.
fn case_dir() -> PathBuf {
    static CASE: AtomicU64 = AtomicU64::new(0);
    let dir = std::env::temp_dir()
        .join(format!("shakerd-read-tests-{}", std::process::id()))
        .join(CASE.fetch_add(1, Ordering::Relaxed).to_string());
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn write_files(specs: &[FileSpec]) -> (PathBuf, Vec<PathBuf>) {
    let dir = case_dir();
    let files = specs
        .iter()
        .enumerate()
        .map(|(k, s)| {
            let p = dir.join(format!("t_{k:03}.mcap"));
            write_file(&p, k, s);
            p
        })
        .collect();
    (dir, files)
}

/// (topic, sequence, log time, publish time, payload) of a message handed over.
type Seen = (String, u32, u64, u64, Vec<u8>);

/// What a read handed over: the messages, the warnings, the summary (or error) as text.
#[derive(Debug)]
struct Got {
    messages: Vec<Seen>,
    warnings: Vec<String>,
    result: Result<String, String>,
}

/// Run a reader (`read_log` or the batch one) and keep what it handed over.
fn got<F>(read: F) -> Got
where
    F: FnOnce(&mut dyn FnMut(LogEvent<'_>) -> Result<(), LogError>) -> Result<LogSummary, LogError>,
{
    let (mut messages, mut warnings) = (Vec::new(), Vec::new());
    let result = read(&mut |ev| {
        match ev {
            LogEvent::Message(ch, m) => messages.push((
                ch.topic.clone(),
                m.sequence,
                m.log_time,
                m.publish_time,
                m.data.clone(),
            )),
            LogEvent::Warning(w) => warnings.push(w.to_string()),
        }
        Ok(())
    });
    Got {
        messages,
        warnings,
        result: result.map(|s| format!("{s:?}")).map_err(|e| e.to_string()),
    }
}

/// Both readers on the same files: the streaming read hands over exactly what the batch one
/// does, with the same summary and cut-file warnings, in the order of log time (equal times by
/// file, then write order), which is the batch read's unless a file goes back before what it
/// had handed over at the previous file; or it says (with a warning) that the log went back in
/// time beyond its window, and then hands over every message all the same.
fn compare(files: &[PathBuf], filter: &Filter) -> Outcome {
    let stream = got(|on| read_log(files, filter, on));
    let batch = got(|on| batch::read_log(files, filter, on));
    match (&stream.result, &batch.result) {
        (Err(a), Err(b)) => {
            assert_eq!(a, b);
            return Outcome::Error;
        }
        (Ok(_), Ok(_)) => {}
        (a, b) => panic!("streaming {a:?}, batch {b:?}"),
    }
    // The cut files' warnings, in file order, and any others about the order.
    let (cut, order): (Vec<&String>, Vec<&String>) = stream
        .warnings
        .iter()
        .partition(|w| batch.warnings.contains(w));
    assert_eq!(
        cut,
        batch.warnings.iter().collect::<Vec<_>>(),
        "the cut files' warnings"
    );
    // The order of log time, equal times by file then write order (file = publish time − log
    // time, write order = sequence). The batch read gives it unless a file goes back before
    // what it already handed over at the previous file (then it is out of order, silently).
    let mut sorted = batch.messages.clone();
    sorted.sort_by_key(|m| (m.2, m.3 - m.2, m.1));
    if order.is_empty() {
        assert_eq!(stream.messages, sorted);
        assert_eq!(stream.result, batch.result, "the summaries");
        if sorted != batch.messages {
            return Outcome::BatchUnsorted;
        }
        // Not in file and write order: the read reordered.
        let written: Vec<(u64, u32)> = stream.messages.iter().map(|m| (m.3 - m.2, m.1)).collect();
        return if written.windows(2).any(|w| w[1] < w[0]) {
            Outcome::Reordered
        } else {
            Outcome::Same
        };
    }
    for w in &order {
        assert!(
            w.contains("out of log-time order") || w.contains("before the start of the log"),
            "{w}"
        );
    }
    if order.iter().all(|w| w.contains("out of log-time order")) {
        // Nothing dropped, nothing twice.
        let mut a = stream.messages.clone();
        let mut b = batch.messages.clone();
        a.sort();
        b.sort();
        assert_eq!(a, b, "the messages, in any order");
        assert!(
            stream.messages.windows(2).any(|w| w[1].2 < w[0].2),
            "warned of messages out of log-time order, yet in order"
        );
    }
    Outcome::Warned
}

#[derive(Debug, PartialEq, Eq)]
enum Outcome {
    /// The batch order, which is the write order.
    Same,
    /// The batch order, which is not the write order.
    Reordered,
    /// The order of log time (file, write order), where the batch read is not.
    BatchUnsorted,
    /// Warned of messages out of log-time order.
    Warned,
    Error,
}

fn filter_gen() -> impl Strategy<Value = Filter> {
    let bound = prop_oneof![
        3 => Just(None),
        1 => (-0.05..0.4f64).prop_map(|s| Some(TimeBound::Relative(s))),
        1 => (10.0..10.4f64).prop_map(|s| Some(TimeBound::Absolute(1000.0 + s))),
    ];
    let topics = prop_oneof![
        2 => Just(None),
        1 => prop::sample::subsequence(TOPICS.to_vec(), 1..=2)
            .prop_map(|t| Some(t.into_iter().map(String::from).collect())),
    ];
    (topics, bound.clone(), bound).prop_map(|(topics, start, end)| Filter { topics, start, end })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Logs the way the recorder writes them (messages late by less than a chunk spans), and
    /// logs far out of log-time order: the same messages in the same order, the same warnings
    /// and summary as the batch read, unless the streaming read warns that the log went back
    /// in time beyond its window, and then still every message.
    #[test]
    fn streaming_delivers_the_batch_order(
        gens in prop::collection::vec(file_gen(), 1..=3),
        wild in prop::bool::weighted(0.25),
        filter in filter_gen(),
    ) {
        let (dir, files) = write_files(&specs(&gens, wild));
        compare(&files, &filter);
        let _ = std::fs::remove_dir_all(&dir);
    }
}

/// Of the random logs as the recorder writes them, few (a message later than any seen before
/// it) go beyond the window: most are compared message by message. Of those far out of order
/// (lags up to 150× a clock step), most are still reordered in the window, whose lateness
/// grows with the lags seen; some are not, and are warned of.
#[test]
fn most_random_logs_are_read_in_the_batch_order() {
    use proptest::strategy::ValueTree;
    use proptest::test_runner::TestRunner;
    let mut runner = TestRunner::deterministic();
    let files = prop::collection::vec(file_gen(), 1..=3);
    for wild in [false, true] {
        let mut count: BTreeMap<String, u32> = BTreeMap::new();
        for _ in 0..100 {
            let gens = files.new_tree(&mut runner).unwrap().current();
            let filter = filter_gen().new_tree(&mut runner).unwrap().current();
            let (dir, paths) = write_files(&specs(&gens, wild));
            *count
                .entry(format!("{:?}", compare(&paths, &filter)))
                .or_default() += 1;
            let _ = std::fs::remove_dir_all(&dir);
        }
        let n = |k: &str| count.get(k).copied().unwrap_or(0);
        eprintln!("wild {wild}: {count:?}");
        if wild {
            assert!(n("Warned") >= 5 && n("Reordered") >= 40, "{count:?}");
        } else {
            assert!(n("Reordered") >= 50 && n("Warned") <= 10, "{count:?}");
        }
    }
}

/// Two files: a chunk that goes back before what was handed over is warned of and handed
/// over at once, after it; nothing is lost.
#[test]
fn a_chunk_back_in_time_is_warned_of_and_delivered() {
    let early: Vec<(usize, u64)> = (0..40).map(|i| (0, 100 + i)).collect();
    let mut late: Vec<(usize, u64)> = (0..40).map(|i| (1, 200 + i)).collect();
    // The second file begins with messages from before everything of the first but its
    // first chunk.
    late.splice(0..0, (0..5).map(|i| (2, 110 + i)));
    let spec = |messages| FileSpec {
        messages,
        chunk: Some(600),
        zstd: false,
        keep_permille: 1000,
    };
    let (dir, files) = write_files(&[spec(early), spec(late)]);
    let g = got(|on| read_log(&files, &Filter::default(), on));
    assert!(g.result.is_ok(), "{:?}", g.result);
    assert_eq!(g.messages.len(), 85);
    assert_eq!(g.warnings.len(), 1, "{:?}", g.warnings);
    let w = &g.warnings[0];
    assert!(
        w.contains("t_001.mcap")
            && w.contains("chunk #1")
            && w.contains("out of log-time order")
            && w.contains("from log time 1000.110 s"),
        "{w}"
    );
    // The five come right after the first file's messages that were final when they were
    // read, before the first file's others and the second file's.
    let times: Vec<u64> = g
        .messages
        .iter()
        .map(|m| (m.2 - BASE_NS) / 1_000_000)
        .collect();
    let k = g.messages.iter().position(|m| m.0 == "/c").unwrap();
    assert!(k > 20 && k < 40, "{times:?}");
    let want: Vec<u64> = (100..100 + k as u64)
        .chain(110..115)
        .chain(100 + k as u64..140)
        .chain(200..240)
        .collect();
    assert_eq!(times, want);
    assert_eq!(compare(&files, &Filter::default()), Outcome::Warned);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The recorder's pattern, a message stamped before the previous ones (a `/samples` batch)
/// across chunk and file boundaries, in the batch order without a warning.
#[test]
fn late_messages_within_the_window_keep_the_batch_order() {
    let mut a = Vec::new();
    let mut b = Vec::new();
    for i in 0..200u64 {
        a.push((1, 1000 + i * 2));
        if i % 10 == 9 {
            a.push((0, 1000 + i * 2 - 15));
        }
    }
    for i in 0..200u64 {
        b.push((1, 1395 + i * 2));
        if i % 10 == 9 {
            b.push((0, 1395 + i * 2 - 15));
        }
    }
    let spec = |messages, zstd| FileSpec {
        messages,
        chunk: Some(2000),
        zstd,
        keep_permille: 1000,
    };
    let (dir, files) = write_files(&[spec(a, true), spec(b, false)]);
    assert_eq!(compare(&files, &Filter::default()), Outcome::Reordered);
    // The late topic alone, in a window: in write order.
    let filter = Filter {
        topics: Some(vec!["/a".into()]),
        start: Some(TimeBound::Relative(0.1)),
        end: Some(TimeBound::Relative(0.7)),
    };
    assert_eq!(compare(&files, &filter), Outcome::Same);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The recorder's pattern with chunks shorter than a batch's span (the flush timer closing
/// chunks after a slow stretch of the plant, or the first chunk of a rotated file): a late
/// message can then land a chunk after messages later than it, and still comes in the batch
/// order, without a warning.
#[test]
fn late_messages_beyond_a_short_chunk_keep_the_batch_order() {
    let mut a = Vec::new();
    for i in 0..400u64 {
        a.push((1, 1000 + i * 2));
        if i % 10 == 9 {
            // A batch of 20 ms, stamped with its first message's time, written after it.
            a.push((0, 1000 + i * 2 - 18));
        }
    }
    // ≈ 6 messages, 12 ms, a chunk.
    let spec = FileSpec {
        messages: a,
        chunk: Some(300),
        zstd: false,
        keep_permille: 1000,
    };
    let (dir, files) = write_files(&[spec]);
    assert_eq!(compare(&files, &Filter::default()), Outcome::Reordered);
    let _ = std::fs::remove_dir_all(&dir);
}

/// The window's lateness is bounded: after a message 6 s late, the window lags by 5 s, not 6: a
/// later one 2 s late is reordered, one 5.5 s late is handed over out of order (not lost), as
/// the first was, with the file's warning.
#[test]
fn the_reorder_window_lags_at_most_five_seconds() {
    let mut a: Vec<(usize, u64)> = (0..3000u64).map(|i| (1, 10_000 + i * 5)).collect();
    // At 15 s: one message stamped 6 s earlier; at 17.5 s, one 2 s earlier; at 22 s, one
    // 5.5 s earlier (which a 6 s window would still reach).
    a.insert(1000, (0, 15_000 - 6_000));
    a.insert(1501, (0, 17_500 - 2_000));
    a.insert(2402, (0, 22_000 - 5_500));
    let spec = FileSpec {
        messages: a,
        chunk: Some(2000),
        zstd: false,
        keep_permille: 1000,
    };
    let (dir, files) = write_files(&[spec]);
    let g = got(|on| read_log(&files, &Filter::default(), on));
    assert!(g.result.is_ok(), "{:?}", g.result);
    assert_eq!(g.messages.len(), 3003);
    // One warning for the file, at its first message beyond the window.
    assert!(
        g.warnings[0].contains("from log time 1009.000 s"),
        "{:?}",
        g.warnings
    );
    let ms_of = |m: &Seen| (m.2 - BASE_NS) / 1_000_000;
    let ms: Vec<u64> = g.messages.iter().map(ms_of).collect();
    // The 5.5 s late one is handed over after later messages: the window did not reach it.
    let late = |m: &Seen| m.0 == "/a";
    let k = g
        .messages
        .iter()
        .position(|m| late(m) && ms_of(m) == 16_500)
        .unwrap();
    assert!(
        ms[..k].iter().any(|&t| t > 16_500),
        "{:?}",
        &ms[k - 2..k + 2]
    );
    // Apart from those two, every message is in log-time order: the 2 s late one too.
    let rest: Vec<u64> = g
        .messages
        .iter()
        .filter(|m| !(late(m) && [9_000, 16_500].contains(&ms_of(m))))
        .map(ms_of)
        .collect();
    assert_eq!(rest.len(), 3001);
    assert!(rest.windows(2).all(|w| w[0] <= w[1]), "out of order");
    assert_eq!(compare(&files, &Filter::default()), Outcome::Warned);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A first file whose later chunk goes back before its first: a relative window stays
/// relative to the start as read when the first message was due, with a warning; the summary
/// has the file's earliest log time.
#[test]
fn an_earlier_start_after_the_window_was_resolved_is_warned_of() {
    let mut messages: Vec<(usize, u64)> = (0..30).map(|i| (0, 100 + i)).collect();
    messages.extend((0..5).map(|i| (1, 50 + i)));
    let (dir, files) = write_files(&[FileSpec {
        messages,
        chunk: Some(600),
        zstd: true,
        keep_permille: 1000,
    }]);
    let filter = Filter {
        start: Some(TimeBound::Relative(0.0)),
        ..Filter::default()
    };
    let mut start_ns = None;
    let g = got(|on| {
        let s = read_log(&files, &filter, on);
        start_ns = s.as_ref().ok().and_then(|s| s.start_ns);
        s
    });
    assert_eq!(g.warnings.len(), 1, "{:?}", g.warnings);
    assert!(
        g.warnings[0].contains("before the start of the log")
            && g.warnings[0].contains("1000.050 s")
            && g.warnings[0].contains("relative to 1000.100 s"),
        "{}",
        g.warnings[0]
    );
    // The five before the start taken are left out; the batch read started at them.
    assert_eq!(g.messages.len(), 30);
    assert_eq!(start_ns, Some(BASE_NS + 50_000_000));
    assert_eq!(compare(&files, &filter), Outcome::Warned);
    let _ = std::fs::remove_dir_all(&dir);
}
