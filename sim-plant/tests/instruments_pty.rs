//! The rig's serial drivers (from `drivers`) against the virtual instruments on real
//! pseudo-terminals: the SCPI set-up and amplitude reach the backend with the output-load
//! correction, the DAQ streams every sample in order, the trigger box fires the armed
//! pattern on the DAQ clock, and a vanished instrument is detected.
//!
//! The backend here is the calibration tone, whose amplitude follows the drive, so the protocols are tested
//! on their own; the HIL test against the plant lives in the workspace `tests/`.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread;
use std::time::Duration;

use drivers::daq::{DaqConfig, DaqStream};
use drivers::scpi::{FunctionGenerator, GeneratorConfig, Load};
use drivers::trigger_box::TriggerBox;
use drivers::{
    ChannelInfo, ChannelRole, DriveOutput, Error, ErrorKind, SampleBatch, SampleSource,
    TriggerOutput, TriggerPattern,
};
use sim_plant::instruments::pty::Pty;
use sim_plant::instruments::server::InstrumentServer;
use sim_plant::instruments::tone::Tone;

const RATE: f64 = 20_000.0;
const DRIVE_HZ: f64 = 70.0;

fn channels() -> Vec<ChannelInfo> {
    let channel = |name: &str, role| ChannelInfo {
        name: name.into(),
        role,
        unit: "V".into(),
    };
    vec![
        channel("accel", ChannelRole::Acceleration),
        channel("ref", ChannelRole::PhaseReference),
    ]
}

fn daq_config() -> DaqConfig {
    DaqConfig {
        sample_rate_hz: RATE,
        channels: channels(),
        range_v: 5.0,
        block_frames: 100,
        reply_timeout: Duration::from_secs(2),
        data_timeout: Duration::from_millis(500),
    }
}

#[test]
fn serial_drivers_run_the_virtual_instruments_over_ptys() {
    let (gen_pty, daq_pty, trig_pty) = (
        Pty::open(None).unwrap(),
        Pty::open(None).unwrap(),
        Pty::open(None).unwrap(),
    );
    let (gen_path, daq_path, trig_path) = (gen_pty.path(), daq_pty.path(), trig_pty.path());
    let shutdown = Arc::new(AtomicBool::new(false));
    let stop = Arc::clone(&shutdown);
    let server = thread::spawn(move || {
        let (gen_pty, daq_pty, trig_pty) = (gen_pty, daq_pty, trig_pty);
        let mut server = InstrumentServer::new(Tone::new(RATE, 2, DRIVE_HZ, 200), DRIVE_HZ)
            .with_generator(Box::new(gen_pty.master.try_clone_native().unwrap()))
            .with_daq(Box::new(daq_pty.master.try_clone_native().unwrap()))
            .with_trigger_box(Box::new(trig_pty.master.try_clone_native().unwrap()));
        let stats = server.run(&stop);
        drop(server);
        drop((gen_pty, daq_pty, trig_pty));
        stats
    });

    // The virtual generator powers up set for 50 Ω, like a 33220A; the driver is told so,
    // and programs half the voltage it wants at the amplifier's high-Z input.
    let config = GeneratorConfig {
        load_setting: Load::Ohms50,
        reset: true,
        min_update_interval: Duration::ZERO,
        ..GeneratorConfig::default()
    };
    let mut generator = FunctionGenerator::open_serial(&gen_path, 115_200, config).unwrap();
    assert!(generator.identity().contains("virtual"));
    generator.set_amplitude(1.5).unwrap();

    let mut daq = DaqStream::open_serial(&daq_path, 921_600, daq_config()).unwrap();
    let mut trig =
        TriggerBox::open_serial(&trig_path, 115_200, RATE, Duration::from_secs(2)).unwrap();
    let pattern = TriggerPattern {
        start_s: 0.1,
        pair_spacing_s: 0.004,
        period_s: 0.05,
        pairs: 4,
    };
    trig.arm(&pattern).unwrap();

    let mut batch = SampleBatch::default();
    let mut expected_index = 0;
    let mut peak: f32 = 0.0;
    while expected_index < (0.4 * RATE) as u64 {
        assert!(daq.read_batch(&mut batch).unwrap());
        assert_eq!(
            batch.first_index, expected_index,
            "samples in order, none lost"
        );
        assert_eq!(batch.lost_before, 0);
        expected_index += batch.frames() as u64;
        peak = batch.channel(0).fold(peak, |m, v| m.max(v.abs()));
    }
    assert!(
        (f64::from(peak) - 1.5).abs() < 0.01,
        "tone amplitude {peak} V, drive 1.5 V"
    );
    assert_eq!(daq.stats().lost_samples, 0);
    assert_eq!(daq.stats().corrupt_frames, 0);

    let mut fired = Vec::new();
    for _ in 0..50 {
        trig.poll_fired(&mut fired).unwrap();
        if fired.len() == 8 {
            break;
        }
        thread::sleep(Duration::from_millis(10));
    }
    assert_eq!(fired.len(), 8, "{fired:?}");
    for f in &fired {
        assert!(
            (f.device_time_s - pattern.pulse_time(f.pulse)).abs() < 1.0 / RATE,
            "{f:?}"
        );
    }

    generator.make_safe().unwrap();
    shutdown.store(true, Ordering::Relaxed);
    let stats = match server.join() {
        Ok(Ok(stats)) => stats,
        Ok(Err(e)) => panic!("the instrument server failed: {e}"),
        Err(_) => panic!("the instrument server thread panicked"),
    };
    assert!(stats.frames >= expected_index);
    // The instruments are gone: the drivers say so instead of hanging.
    let err = daq.read_batch(&mut batch).unwrap_err();
    assert!(
        matches!(err.kind(), ErrorKind::Disconnected | ErrorKind::Timeout),
        "{err}"
    );
    let err = generator.set_amplitude(1.0).unwrap_err();
    assert!(
        matches!(err.kind(), ErrorKind::Disconnected | ErrorKind::Timeout),
        "{err}"
    );
}

/// `unplug_daq` closes the DAQ's port (the driver sees the device gone, its path too) and
/// `plug_daq` brings a fresh DAQ up at the same path, which the driver sets up again and
/// which streams from its index 0.
#[test]
fn an_unplugged_daq_is_seen_gone_and_a_fresh_one_streams_from_index_0() {
    let dir = std::env::temp_dir().join(format!("sim-plant-unplug-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let link = dir.join("daq");
    let first = Pty::open(Some(&link)).unwrap();
    let shutdown = Arc::new(AtomicBool::new(false));
    let unplug = Arc::new(AtomicBool::new(false));
    let plug = Arc::new(AtomicBool::new(false));
    let (stop, unplug_s, plug_s, link_s) =
        (shutdown.clone(), unplug.clone(), plug.clone(), link.clone());
    let server = thread::spawn(move || {
        let mut pty = Some(first);
        let io = pty.as_ref().unwrap().master.try_clone_native().unwrap();
        let mut server = InstrumentServer::new(Tone::new(RATE, 2, DRIVE_HZ, 200), DRIVE_HZ)
            .with_daq(Box::new(io));
        server
            .run_with(&stop, |server, _| {
                if unplug_s.swap(false, Ordering::AcqRel) {
                    assert!(server.unplug_daq());
                    pty = None;
                }
                if plug_s.swap(false, Ordering::AcqRel) {
                    let p = Pty::open(Some(&link_s)).unwrap();
                    server.plug_daq(Box::new(p.master.try_clone_native().unwrap()));
                    pty = Some(p);
                }
            })
            .unwrap();
    });
    let path = link.display().to_string();
    let mut daq = DaqStream::open_serial(&path, 921_600, daq_config()).unwrap();
    let mut batch = SampleBatch::default();
    for _ in 0..5 {
        assert!(daq.read_batch(&mut batch).unwrap());
    }
    unplug.store(true, Ordering::Release);
    let err = loop {
        match daq.read_batch(&mut batch) {
            Ok(_) => continue,
            Err(e) => break e,
        }
    };
    assert!(
        matches!(err.kind(), ErrorKind::Disconnected | ErrorKind::Timeout),
        "{err}"
    );
    drop(daq);
    // Gone with its path.
    assert!(DaqStream::open_serial(&path, 921_600, daq_config()).is_err());
    plug.store(true, Ordering::Release);
    // The server plugs the fresh DAQ in on its next turn: allow it 2 s.
    let mut attempts = 0;
    let mut daq = loop {
        match DaqStream::open_serial(&path, 921_600, daq_config()) {
            Ok(d) => break d,
            Err(_) if attempts < 100 => {
                attempts += 1;
                thread::sleep(Duration::from_millis(20));
            }
            Err(e) => panic!("the replugged DAQ never answered: {e}"),
        }
    };
    assert!(daq.read_batch(&mut batch).unwrap());
    assert_eq!(batch.first_index, 0, "the fresh DAQ starts at index 0");
    let mut next = batch.first_index + batch.frames() as u64;
    for _ in 0..5 {
        assert!(daq.read_batch(&mut batch).unwrap());
        assert_eq!(batch.first_index, next);
        assert_eq!(batch.lost_before, 0);
        next += batch.frames() as u64;
    }
    assert_eq!(daq.stats().lost_samples, 0);
    drop(daq);
    shutdown.store(true, Ordering::Release);
    server.join().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}
