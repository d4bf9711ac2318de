//! `shakerd tune` on the plant: the ultimate point its relay experiment reports is what the
//! plant does under a proportional gain, and its fragment is a `[control]` table the config
//! takes.

use std::path::Path;
use std::process::Command;

use crate::util;
use daemon::config::Config;

/// The plant's true Γ per drive period (`/truth`) from `from_s` on, from the log alone.
fn true_gamma(log: &Path, from_s: f64, to_s: f64) -> Vec<f64> {
    let msgs = util::read_mcap(log, false);
    util::json(&msgs, "/truth")
        .iter()
        .filter(|r| (from_s..to_s).contains(&r["t_s"].as_f64().unwrap()))
        .map(|r| r["gamma"].as_f64().unwrap())
        .collect()
}

/// Device times of the first and the last `/control` cycle in the running phase.
fn running_span(log: &Path) -> (f64, f64) {
    let msgs = util::read_mcap(log, false);
    let t: Vec<f64> = util::json(&msgs, "/control")
        .iter()
        .filter(|r| r["phase"] == "running")
        .map(|r| r["t_s"].as_f64().unwrap())
        .collect();
    (t[0], t[t.len() - 1])
}

#[test]
fn tune_finds_the_gain_at_which_the_plant_starts_to_oscillate_and_writes_gains_the_config_takes() {
    let dir = util::out_dir("tune");
    let frag = dir.join("gains.toml");
    let out = Command::new(system_tests::shakerd())
        .args(["tune", "--json", "--out"])
        .arg(dir.join("logs"))
        .arg("--write")
        .arg(&frag)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let r: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let c = &r["relay"]["cycle"];
    assert!(c["periods"].as_u64().unwrap() >= 20, "{r}");
    let (tu, ku) = (
        c["period_s"].as_f64().unwrap(),
        c["ultimate_gain_v"].as_f64().unwrap(),
    );
    assert!(tu > 0.0 && ku > 0.0, "{r}");

    // The fragment is a [control] table the config accepts, with the reported gains.
    let written = std::fs::read_to_string(&frag).unwrap();
    let cfg = Config::parse(&format!("{}\n{written}", util::plant_default()), "fragment")
        .unwrap_or_else(|e| panic!("{e}\n{written}"));
    assert_eq!(cfg.control.kp, r["proposed"]["kp"].as_f64().unwrap());
    assert_eq!(cfg.control.ti_s, r["proposed"]["ti_s"].as_f64().unwrap());
    // Ziegler–Nichols, the default: kp = 0.45 Ku and ti = Tu / 1.2 to three digits.
    assert_eq!(r["rule"], "ziegler-nichols");
    assert!(
        (cfg.control.kp / (0.45 * ku) - 1.0).abs() < 5e-3,
        "{written}"
    );
    assert!(
        (cfg.control.ti_s / (tu / 1.2) - 1.0).abs() < 5e-3,
        "{written}"
    );
    // A second --write to the same file is refused, and the file is left as it was.
    let again = Command::new(system_tests::shakerd())
        .args(["tune", "--out"])
        .arg(dir.join("logs"))
        .arg("--write")
        .arg(&frag)
        .output()
        .unwrap();
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("exists"));
    assert_eq!(std::fs::read_to_string(&frag).unwrap(), written);

    // What the plant did during the relay: its true Γ oscillated at the reported period.
    let relay_log = Path::new(r["relay_log"][0].as_str().unwrap());
    let (t0, t1) = (
        r["relay"]["relay_window_s"][0].as_f64().unwrap(),
        r["relay"]["relay_window_s"][1].as_f64().unwrap(),
    );
    let g = true_gamma(relay_log, t0 + 0.2, t1);
    let (_, period_s) = util::band_near(&g, tu);
    assert!(
        (period_s / tu - 1.0).abs() < 0.2,
        "the plant's Γ oscillated with period {period_s} s, the relay reported {tu} s"
    );

    // Ku is where a proportional loop stops damping: Γ held at half of it scatters little;
    // at 1.5 Ku it oscillates near Tu, far more. (Integral time 0.5 s: ≈ 1° of phase at
    // 2π/Tu.)
    let mut near_tu = Vec::new();
    for f in [0.5, 1.5] {
        let name = format!("tune_kp_{f}");
        let text = util::config_text(
            "",
            &[],
            &format!("[control]\nkp = {}\nti_s = 0.5\ntt_s = 0.5\n", f * ku),
        );
        let s = util::run(&name, &text, 20.0, None);
        let log = &s.recorder.files[0];
        let (from, to) = running_span(log);
        assert!(
            to - from > 5.0,
            "kp = {f} Ku: running from {from} s to {to} s"
        );
        near_tu.push(util::band_near(&true_gamma(log, from + 1.0, to), tu));
    }
    let ((lo, _), (hi, p_hi)) = (near_tu[0], near_tu[1]);
    eprintln!("true Γ rms near Tu: {lo} at 0.5 Ku, {hi} at 1.5 Ku, peak at {p_hi} s; Tu {tu} s");
    assert!(
        hi > 3.0 * lo,
        "true Γ rms near Tu: {lo} at 0.5 Ku against {hi} at 1.5 Ku (Ku = {ku} V)"
    );
    assert!(
        (p_hi / tu - 1.0).abs() < 0.25,
        "at 1.5 Ku the plant oscillated with period {p_hi} s, Tu = {tu} s"
    );
}
