//! Throughput of the DAQ path over a pseudo-terminal: the virtual DAQ streams a calibration
//! tone (default 4 channels × 51.2 kHz, the rate of commercial vibration controllers), paced
//! to the wall clock, and `drivers::daq::DaqStream` reads it as `shakerd` would. Prints the
//! frames received, lost and corrupt, the data rate and the CPU time of the process (both
//! ends) per second of stream.
//!
//! `cargo run --release -p sim-plant --example daq_pty_throughput -- [SECONDS] [CHANNELS] [RATE_HZ]`

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use drivers::daq::{DaqConfig, DaqStream};
use drivers::{SampleBatch, SampleSource};
use sim_plant::instruments::pty::Pty;
use sim_plant::instruments::server::InstrumentServer;
use sim_plant::instruments::tone::Tone;

/// User plus system CPU time of this process, in s (Linux `/proc/self/stat`, 100 Hz ticks).
fn cpu_s() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let fields: Vec<&str> = stat
        .rsplit(')')
        .next()
        .unwrap_or("")
        .split_whitespace()
        .collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|f| f.parse::<f64>().ok())
            .unwrap_or(0.0)
    };
    (ticks(11) + ticks(12)) / 100.0
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let seconds: f64 = args.next().map_or(Ok(10.0), |a| a.parse())?;
    let channels: usize = args.next().map_or(Ok(4), |a| a.parse())?;
    let rate: f64 = args.next().map_or(Ok(51_200.0), |a| a.parse())?;

    let tone = Tone::new(rate, channels, 70.0, 512);
    let info = tone.stream_info().clone();
    let pty = Pty::open(None)?;
    let path = pty.path();
    let stop = Arc::new(AtomicBool::new(false));
    let server_stop = Arc::clone(&stop);
    let master = pty.master.try_clone_native()?;
    let server = std::thread::spawn(move || {
        let mut server = InstrumentServer::new(tone, 70.0).with_daq(Box::new(master));
        let stats = server.run(&server_stop);
        drop(pty);
        stats
    });

    let config = DaqConfig {
        sample_rate_hz: rate,
        channels: info.channels,
        range_v: 10.0,
        block_frames: 256,
        reply_timeout: Duration::from_secs(2),
        data_timeout: Duration::from_secs(1),
    };
    let mut daq = DaqStream::open_serial(&path, 4_000_000, config)?;
    let (t0, cpu0) = (Instant::now(), cpu_s());
    let mut batch = SampleBatch::default();
    let mut frames = 0u64;
    while frames < (seconds * rate) as u64 {
        daq.read_batch(&mut batch)?;
        frames += batch.frames() as u64;
    }
    let (wall, cpu) = (t0.elapsed().as_secs_f64(), cpu_s() - cpu0);
    stop.store(true, Ordering::Relaxed);
    let served = server.join().map_err(|_| "server thread panicked")??;
    let stats = daq.stats();
    println!(
        "{channels} channels × {rate} Hz over {path}: {frames} frames in {wall:.2} s wall \
         ({:.0} frames/s, {:.2} MB/s on the wire), lost {}, corrupt frames {}, skipped bytes {}; \
         CPU {:.3} s per s of stream (both ends); server produced {} frames",
        frames as f64 / wall,
        served.daq_bytes as f64 / wall / 1e6,
        stats.lost_samples,
        stats.corrupt_frames,
        stats.skipped_bytes,
        cpu / wall,
        served.frames,
    );
    Ok(())
}
