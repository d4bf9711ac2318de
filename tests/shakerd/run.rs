//! Closed-loop behaviour on the default plant.

use crate::util::{self, config_text};

/// The loop converges to the setpoint and holds it; the soft start and soft stop run; the
/// log holds one `/control` message per measured cycle and every frame.
#[test]
fn holds_the_setpoint_and_logs_everything() {
    let text = config_text("", &[], "");
    let sp = daemon::config::Config::embedded().unwrap().control.setpoint;
    let s = util::run("holds_the_setpoint", &text, 10.0, None);
    assert_eq!(s.events.first().map(String::as_str), Some("start"));
    for kind in ["soft_start", "running", "duration_reached", "safe"] {
        assert!(
            s.events.iter().any(|e| e == kind),
            "no {kind} in {:?}",
            s.events
        );
    }
    assert!(s.running_cycles > 200, "{s:?}");
    assert!(
        (s.gamma_mean - sp).abs() < 0.005 * sp,
        "Γ mean {}",
        s.gamma_mean
    );
    // The paper's rig held Γ = 2.29 ± 0.02 (0.9 %) under PID; the cycle-to-cycle scatter
    // of the fluidized grains' load alone is 0.4–0.6 % per cycle here, so the bound is the
    // paper's, not a figure from one trajectory.
    assert!(s.gamma_std_percent < 0.9, "Γ std {} %", s.gamma_std_percent);
    assert_eq!(s.dropped_samples, 0);
    assert_eq!(s.dropped_records, 0);

    let msgs = util::read_mcap(&s.recorder.files[0], false);
    let control = util::json(&msgs, "/control");
    assert_eq!(control.len() as u64, s.cycles);
    util::assert_drive_limits(&control, 5.0, 5.0);
    let frames: usize = util::samples(&msgs).iter().map(|b| b.accel.len()).sum();
    assert_eq!(frames as u64, s.frames);
    // The soft stop ramps the drive down to 0 V.
    let stopping: Vec<f64> = control
        .iter()
        .filter(|c| c["phase"] == "stopping")
        .map(|c| c["drive_v"].as_f64().unwrap())
        .collect();
    assert!(
        stopping.len() > 5 && stopping.windows(2).all(|w| w[1] <= w[0]),
        "{stopping:?}"
    );
    let events = util::json(&msgs, "/events");
    assert_eq!(events.last().unwrap()["drive_v"].as_f64(), Some(0.0));
    assert_eq!(util::event_kinds(&msgs), s.events);
    // Ground truth agrees with the estimate once settled.
    let truth = util::json(&msgs, "/truth");
    assert!(!truth.is_empty());
    let running: Vec<_> = control.iter().filter(|c| c["phase"] == "running").collect();
    let t_end = running.last().unwrap()["t_s"].as_f64().unwrap();
    let true_g: Vec<f64> = truth
        .iter()
        .filter(|t| t["t_s"].as_f64().unwrap() > t_end - 2.0 && t["t_s"].as_f64().unwrap() < t_end)
        .map(|t| t["gamma"].as_f64().unwrap())
        .collect();
    let mean = true_g.iter().sum::<f64>() / true_g.len() as f64;
    assert!((mean - sp).abs() < 0.01 * sp, "true Γ {mean}");
    // `/control` and `/truth` number the drive periods alike: joined by number, the measured
    // Γ is the true Γ of the same period (0.3 % rms apart when they were one period off).
    let by_cycle: std::collections::BTreeMap<u64, f64> = truth
        .iter()
        .map(|t| (t["cycle"].as_u64().unwrap(), t["gamma"].as_f64().unwrap()))
        .collect();
    let diffs: Vec<f64> = running
        .iter()
        .filter_map(|c| {
            let g = c["gamma"].as_f64().unwrap();
            by_cycle
                .get(&c["cycle"].as_u64().unwrap())
                .map(|t| (g - t) / t)
        })
        .collect();
    assert!(diffs.len() > 200, "{} cycles joined", diffs.len());
    let rms = (diffs.iter().map(|d| d * d).sum::<f64>() / diffs.len() as f64).sqrt();
    assert!(
        rms < 5e-4,
        "measured vs true Γ by cycle number: {:.4} % rms",
        100.0 * rms
    );
}

/// The paper's quench as data: settle at Γ_f = 2, jump to 2.4, ramp to 2.5; a video window
/// of 2 s gives exactly 10 pairs, each pulse logged with its commanded and acknowledged time.
#[test]
fn protocol_and_video_run_from_the_config() {
    let extra = r#"
[[protocol.step]]
kind = "settle_then_jump"
settle_gamma = 2.0
settle_s = 3.0
gamma = 2.4
duration_s = 3.0

[[protocol.step]]
kind = "ramp"
gamma = 2.5
duration_s = 2.0

[[protocol.video]]
start_s = 1.0
duration_s = 2.0
"#;
    let text = config_text("", &[], extra);
    let s = util::run("protocol_and_video", &text, 0.0, None);
    assert!(
        s.events.iter().any(|e| e == "protocol_complete"),
        "{:?}",
        s.events
    );
    assert_eq!(s.triggers, 20);
    assert_eq!(s.videos, 1);
    let msgs = util::read_mcap(&s.recorder.files[0], false);
    let trig = util::json(&msgs, "/triggers");
    assert_eq!(trig.len(), 20);
    for (k, t) in trig.iter().enumerate() {
        assert_eq!(t["pulse"].as_u64(), Some(k as u64));
        let c = t["commanded_s"].as_f64().unwrap();
        let a = t["acknowledged_s"].as_f64().unwrap();
        assert!(
            (a - c).abs() < 1e-3,
            "pulse {k}: commanded {c}, acknowledged {a}"
        );
    }
    let p0 = trig[0]["commanded_s"].as_f64().unwrap();
    assert!((trig[1]["commanded_s"].as_f64().unwrap() - p0 - 0.004).abs() < 1e-9);
    assert!((trig[2]["commanded_s"].as_f64().unwrap() - p0 - 0.2).abs() < 1e-9);

    // The setpoint follows the schedule, and Γ follows the setpoint.
    let control = util::json(&msgs, "/control");
    let running: Vec<_> = control.iter().filter(|c| c["phase"] == "running").collect();
    let t0 = running[0]["t_s"].as_f64().unwrap();
    let at = |t: f64| {
        running
            .iter()
            .find(|c| c["t_s"].as_f64().unwrap() >= t0 + t)
            .map(|c| {
                (
                    c["setpoint"].as_f64().unwrap(),
                    c["gamma"].as_f64().unwrap(),
                )
            })
            .unwrap()
    };
    let (sp, g) = at(2.9);
    assert!(
        (sp - 2.0).abs() < 1e-9 && (g - 2.0).abs() < 0.02,
        "settle: {sp} {g}"
    );
    let (sp, g) = at(5.9);
    assert!(
        (sp - 2.4).abs() < 1e-9 && (g - 2.4).abs() < 0.03,
        "after the jump: {sp} {g}"
    );
    let (sp, _) = at(7.0);
    assert!((sp - 2.45).abs() < 0.01, "mid-ramp: {sp}");
}

/// Virtual time is deterministic: the same seed gives the same Γ, bit for bit.
#[test]
fn same_seed_same_run() {
    let text = config_text("", &[], "");
    let a = util::run("same_seed_a", &text, 3.0, None);
    let b = util::run("same_seed_b", &text, 3.0, None);
    let ga: Vec<u64> = util::json(&util::read_mcap(&a.recorder.files[0], false), "/control")
        .iter()
        .map(|c| c["gamma"].as_f64().unwrap().to_bits())
        .collect();
    let gb: Vec<u64> = util::json(&util::read_mcap(&b.recorder.files[0], false), "/control")
        .iter()
        .map(|c| c["gamma"].as_f64().unwrap().to_bits())
        .collect();
    assert!(!ga.is_empty());
    assert_eq!(ga, gb);
}

/// The quick start (`shakerd run` on the embedded default, its own duration and video)
/// shows the phenomenon: the plant's grains go absorbing and settle there at least once,
/// the drive the plant received is higher while they do (the PID's answer), and the log
/// holds the camera triggers of the video, as an independent reader counts them.
#[test]
fn quick_start_run_shows_a_transition_and_a_video() {
    let text = daemon::config::EMBEDDED_DEFAULT;
    let cfg = daemon::config::Config::parse(text, "embedded").unwrap_or_else(|e| panic!("{e}"));
    let opts = daemon::runtime::RunOptions {
        out_dir: Some(util::out_dir("quick_start")),
        name: Some("quick_start".into()),
        ..daemon::runtime::RunOptions::default()
    };
    let s = daemon::runtime::run(&cfg, text, &opts).unwrap_or_else(|e| panic!("{e:#}"));
    let st = s.stages.as_ref().expect("a plant run reports its stages");
    assert!(st.transitions_to_absorbing >= 1, "{st:?}");
    assert!(
        st.drive_absorbing_v.n > 0 && st.drive_fluid_v.n > 0,
        "settled periods in both states: {st:?}"
    );
    assert!(
        st.drive_absorbing_v.mean > st.drive_fluid_v.mean,
        "V_s must rise in the absorbing state: {st:?}"
    );
    // Γ held through it: the true Γ of both states within 1 % of the setpoint.
    for g in [st.gamma_fluid.mean, st.gamma_absorbing.mean] {
        assert!((g - s.setpoint).abs() < 0.01 * s.setpoint, "{st:?}");
    }
    // One 10 s video: 50 pairs of pulses, each logged.
    assert_eq!(s.videos, 1);
    let msgs = util::read_mcap(&s.recorder.files[0], false);
    assert_eq!(util::json(&msgs, "/triggers").len(), 100);
}

/// A paced plant simulates a little ahead of the control thread: every period it simulated
/// in the `running` phase still reaches the log's `/truth` and the summary's stage analysis,
/// as many as an independent reader counts in the log between the phase's start and the
/// stop (the last ones drained at exit, when the plant may have been busy).
#[test]
fn a_paced_run_analyses_every_period_of_its_running_phase() {
    let text = config_text("", &[], "");
    let cfg = daemon::config::Config::parse(&text, "paced_stages").unwrap();
    let opts = daemon::runtime::RunOptions {
        duration_s: Some(8.0),
        out_dir: Some(util::out_dir("paced_stages")),
        paced: Some(true),
        name: Some("paced_stages".into()),
        ..Default::default()
    };
    let s = daemon::runtime::run(&cfg, &text, &opts).unwrap_or_else(|e| panic!("{e:#}"));
    assert!(s.paced);
    let st = s.stages.as_ref().expect("a plant run reports its stages");
    let msgs = util::read_mcap(&s.recorder.files[0], false);
    let event_t = |kind: &str| {
        util::json(&msgs, "/events")
            .iter()
            .find(|e| e["kind"] == kind)
            .and_then(|e| e["t_s"].as_f64())
            .unwrap_or_else(|| panic!("no {kind} event"))
    };
    let (start, stop) = (event_t("running"), event_t("duration_reached"));
    let truth = util::json(&msgs, "/truth");
    let in_phase = truth
        .iter()
        .filter(|t| t["has_grains"] == true)
        .filter(|t| (start..=stop).contains(&t["t_s"].as_f64().unwrap()))
        .count();
    // The phase starts at the end of the cycle that reached the setpoint, its event at the
    // end of that batch: a period either way.
    assert!(
        st.periods.abs_diff(in_phase) <= 2,
        "the stage analysis covers {} periods, the log holds {in_phase} in [{start}, {stop}] s",
        st.periods
    );
    // The log's truth goes on to the end of the run.
    let last = truth.last().unwrap()["t_s"].as_f64().unwrap();
    let (safe, period) = (event_t("safe"), 1.0 / cfg.sensor.drive_frequency_hz);
    assert!(
        last > safe - 2.0 * period,
        "the last /truth period ends at {last} s, the drive was safe at {safe} s"
    );
}
