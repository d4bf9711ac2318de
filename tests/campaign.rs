//! `cellsim campaign` as a user runs it, on this machine: plan, run, status, collect; the
//! results equal those of the single-run commands; bad input is an error that names the
//! file, key or task; a task stopped by SIGUSR1 resumes from its checkpoint and ends with
//! the same bits as one never stopped; a stopped closed-loop campaign stops its shakerd run.
//!
//! The Slurm executor is tested against a real one-node cluster in `campaign_slurm.rs`.

mod campaign_util;

use std::time::Duration;

use campaign_util::*;
use serde_json::Value;

/// Four quick homogeneous tasks: 150 and 170 grains in a 20σ box (absorbed within ~200 T).
const QUICK: &str = r#"
name = "quick"
protocol = "homogeneous"
params = "box.toml"
realizations = 2
seed = 1
[settings]
t_max = 400
[grid]
n = [150, 170]
"#;

/// The base parameters of the campaigns here: paper-md in a 20σ box.
const BOX: &str = "lx = 20.0\nly = 20.0\n";

#[test]
fn a_local_campaign_plans_runs_and_collects_what_the_single_runs_give() {
    let t = Scratch::new();
    t.write("box.toml", BOX);
    let file = t.write("quick.toml", QUICK);
    let dir = t.path("quick");
    let out = cellsim_ok(&["campaign", "plan", s(&file), "--dir", s(&dir)]);
    assert!(out.contains("planned 4 tasks"), "{out}");
    let again = cellsim_ok(&["campaign", "plan", s(&file), "--dir", s(&dir)]);
    assert!(again.contains("nothing changed"), "{again}");

    let out = cellsim_ok(&[
        "campaign",
        "run",
        s(&dir),
        "--executor",
        "local",
        "--jobs",
        "2",
    ]);
    assert!(out.contains("4 done now"), "{out}");
    let status: Value = json(&cellsim_ok(&["campaign", "status", s(&dir), "--json"]));
    assert_eq!(status["done"], 4, "{status}");

    // Each realization's τ is what `cellsim homogeneous` gives for that seed.
    let c: Value = json(&cellsim_ok(&["campaign", "collect", s(&dir), "--json"]));
    assert_eq!(c["results"], 4);
    let points = c["tables"]["points"].as_array().expect("points");
    assert_eq!(points.len(), 2);
    for p in points {
        let n = p["n"].as_f64().unwrap() as usize;
        let direct: Value = json(&cellsim_ok(&[
            "homogeneous",
            "--params",
            s(&t.path("box.toml")),
            "--n",
            &n.to_string(),
            "--runs",
            "2",
            "--t-max",
            "400",
            "--seed",
            "1",
            "--json",
        ]));
        let taus: Vec<Value> = direct["runs"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|r| !r["tau"].is_null())
            .map(|r| r["tau"].clone())
            .collect();
        assert_eq!(p["taus"].as_array().unwrap(), &taus, "N = {n}");
        assert!(!taus.is_empty(), "N = {n}: nothing absorbed within 400 T");
        let mean = direct["summary"]["tau_mean"].as_f64().unwrap();
        assert_eq!(p["stats"]["mean_absorbed"].as_f64().unwrap(), mean);
    }
    // Two N per variant are too few for the three-parameter ⟨τ⟩(N) fit: said, not faked.
    let note = c["tables"]["variants"][0]["note"].as_str().unwrap_or("");
    assert!(note.contains("at least 4"), "{c}");

    let r = result(&dir, 0);
    assert_eq!(r["provenance"]["program"], "cellsim");
    assert!(r["provenance"]["wall_s"].as_f64().unwrap() > 0.0);
    assert_eq!(r["task"]["params"]["lx"], 20.0);

    let plots = t.path("plots");
    cellsim_ok(&["campaign", "collect", s(&dir), "--plots", s(&plots)]);
    for f in ["quick-tau-vs-n.png", "quick-sigma-vs-tau.png"] {
        let bytes = std::fs::read(plots.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert!(bytes.starts_with(b"\x89PNG\r\n\x1a\n"), "{f} is not a PNG");
    }
    let svg = std::fs::read_to_string(plots.join("quick-tau-vs-n.svg")).unwrap();
    assert!(svg.starts_with("<svg"), "not an SVG");

    // Running again runs nothing and changes no result.
    let before = std::fs::read(dir.join("results/task-000003.json")).unwrap();
    let out = cellsim_ok(&["campaign", "run", s(&dir)]);
    assert!(out.contains("0 done now, 4 done before"), "{out}");
    assert_eq!(
        std::fs::read(dir.join("results/task-000003.json")).unwrap(),
        before
    );
}

#[test]
fn bad_input_names_the_file_the_key_or_the_task() {
    let t = Scratch::new();
    t.write("box.toml", BOX);
    let base = "name = \"bad\"\nprotocol = \"homogeneous\"\nparams = \"box.toml\"\n";
    let cases = [
        (
            "unknown.toml",
            format!("{base}colour = 3\n[grid]\nn = [10]\n"),
            "unknown field `colour`",
        ),
        (
            "key.toml",
            format!("{base}[grid]\n\"grain.alpah_t\" = [0.3]\n"),
            "no key `alpah_t`",
        ),
        ("empty.toml", format!("{base}[grid]\n"), "the grid is empty"),
        (
            "list.toml",
            format!("{base}[grid]\nn = []\n"),
            "grid.n: the list is empty",
        ),
        (
            "range.toml",
            format!("{base}[grid]\nn = \"10:5:1\"\n"),
            "bad range",
        ),
        (
            "value.toml",
            format!("{base}[grid]\nlz = [2.5]\n"),
            "lz must lie in (1, 2)",
        ),
        ("type.toml", format!("{base}[grid]\nn = [1.5]\n"), "integer"),
    ];
    for (name, text, want) in &cases {
        let file = t.write(name, text);
        let e = cellsim_err(&["campaign", "plan", s(&file), "--dir", s(&t.path("d"))]);
        assert!(e.contains(want) && e.contains(name), "{name}: {e}");
        assert!(
            !t.path("d").exists(),
            "{name}: a refused plan wrote a directory"
        );
    }

    let file = t.write("quick.toml", QUICK);
    let dir = t.path("quick");
    cellsim_ok(&["campaign", "plan", s(&file), "--dir", s(&dir)]);
    let other = t.write("other.toml", &QUICK.replace("t_max = 400", "t_max = 300"));
    let e = cellsim_err(&["campaign", "plan", s(&other), "--dir", s(&dir)]);
    assert!(e.contains("holds campaign \"quick\""), "{e}");
    let e = cellsim_err(&["campaign", "task", s(&dir), "99"]);
    assert!(e.contains("no task 99") && e.contains("0 to 3"), "{e}");
    let e = cellsim_err(&["campaign", "status", s(&t.path("nowhere"))]);
    assert!(e.contains("not a campaign directory"), "{e}");

    // A result cut short is named, and neither used nor replaced.
    cellsim_ok(&["campaign", "task", s(&dir), "0"]);
    let r0 = dir.join("results/task-000000.json");
    let full = std::fs::read(&r0).unwrap();
    std::fs::write(&r0, &full[..full.len() / 2]).unwrap();
    let e = cellsim_err(&["campaign", "collect", s(&dir)]);
    assert!(
        e.contains("task-000000.json") && e.contains("not a complete result"),
        "{e}"
    );
    let e = cellsim_err(&["campaign", "task", s(&dir), "0"]);
    assert!(e.contains("not a complete result"), "{e}");
    assert_eq!(std::fs::read(&r0).unwrap(), &full[..full.len() / 2]);
    std::fs::write(&r0, &full).unwrap();

    // Another campaign's result under this campaign's name is refused.
    let other_dir = t.path("other");
    cellsim_ok(&["campaign", "plan", s(&other), "--dir", s(&other_dir)]);
    std::fs::copy(&r0, other_dir.join("results/task-000000.json")).unwrap();
    let e = cellsim_err(&["campaign", "collect", s(&other_dir)]);
    assert!(e.contains("belongs to another campaign"), "{e}");

    // No Slurm here: the executor says so instead of failing obscurely.
    let e = cellsim_err_env(
        &["campaign", "run", s(&dir), "--executor", "slurm"],
        &[("PATH", s(&t.path("empty-path")))],
    );
    assert!(e.contains("`sbatch` not found"), "{e}");
}

#[test]
fn a_task_stopped_by_sigusr1_resumes_from_its_checkpoint_to_the_same_bits() {
    let t = Scratch::new();
    t.write("box.toml", BOX);
    // 260 grains in a 20σ box stay fluid: the realization runs its whole t_max.
    let file = t.write(
        "long.toml",
        "name = \"long\"\nprotocol = \"homogeneous\"\nparams = \"box.toml\"\n\
         [settings]\nt_max = 800\n[grid]\nn = [260]\n[resources]\ncheckpoint_every = 20\n",
    );
    let (stopped, straight) = (t.path("stopped"), t.path("straight"));
    for d in [&stopped, &straight] {
        cellsim_ok(&["campaign", "plan", s(&file), "--dir", s(d)]);
    }
    let reference = spawn_cellsim(&["campaign", "task", s(&straight), "0"]);

    let ckpt = stopped.join("checkpoints/task-000000.ckpt");
    let mut progress = Vec::new();
    for _ in 0..2 {
        let child = spawn_cellsim(&["campaign", "task", s(&stopped), "0"]);
        let since = std::fs::metadata(&ckpt).and_then(|m| m.modified()).ok();
        wait_for(Duration::from_secs(120), "a new checkpoint", || {
            std::fs::metadata(&ckpt)
                .and_then(|m| m.modified())
                .ok()
                .is_some_and(|m| Some(m) != since)
        });
        signal(&child, "USR1");
        let out = child.wait_with_output().unwrap();
        assert_eq!(
            out.status.code(),
            Some(75),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let st: Value = json(&cellsim_ok(&["campaign", "status", s(&stopped), "--json"]));
        let p = st["not_done"]["0"]["checkpoint"]
            .as_u64()
            .expect("checkpoint progress");
        assert!(p > 0 && p < 800, "{st}");
        progress.push(p);
    }
    assert!(progress[1] > progress[0], "{progress:?}");
    cellsim_ok(&["campaign", "task", s(&stopped), "0"]);
    assert!(!ckpt.exists(), "the checkpoint outlived the result");
    let out = reference.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    let (a, b) = (result(&stopped, 0), result(&straight, 0));
    assert_eq!(
        a["output"], b["output"],
        "resumed and uninterrupted runs differ"
    );
    assert_eq!(a["output"]["t_end"], 800.0);
    assert_eq!(a["provenance"]["resumed_from"].as_u64(), Some(progress[1]));
    assert!(b["provenance"]["resumed_from"].is_null());
}

#[test]
fn the_committed_campaign_files_plan() {
    let t = Scratch::new();
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/campaigns");
    // The files, and those one folder down (configs/campaigns/identification/).
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap() {
        let path = entry.unwrap().path();
        if path.is_dir() {
            for e in std::fs::read_dir(&path).unwrap() {
                files.push(e.unwrap().path());
            }
        } else {
            files.push(path);
        }
    }
    let mut seen = 0;
    for path in files
        .into_iter()
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
    {
        let text = std::fs::read_to_string(&path).unwrap();
        // Closed-loop files are checked by shakerd itself, which this test does not build.
        if text.contains("protocol = \"closed-loop\"") {
            continue;
        }
        let d = t.path(&format!("d{seen}"));
        let out = cellsim_ok(&["campaign", "plan", s(&path), "--dir", s(&d)]);
        assert!(out.contains("planned"), "{}: {out}", path.display());
        seen += 1;
    }
    assert!(seen >= 12, "only {seen} campaign files");
}

/// Plan `file` into `dir`, run it here and return `collect --json`.
fn plan_run_collect(file: &std::path::Path, dir: &std::path::Path) -> Value {
    cellsim_ok(&["campaign", "plan", s(file), "--dir", s(dir)]);
    cellsim_ok(&["campaign", "run", s(dir)]);
    json(&cellsim_ok(&["campaign", "collect", s(dir), "--json"]))
}

#[test]
fn a_nucleus_campaign_reports_lambda_and_refuses_a_fit_without_a_transition() {
    let t = Scratch::new();
    t.write("box.toml", BOX);
    let file = t.write(
        "nuc.toml",
        "name = \"nuc\"\nprotocol = \"nucleus\"\nparams = \"box.toml\"\nrealizations = 2\n\
         [settings]\nt_max = 150\n[grid]\nn = [260]\nradius = [0, 4, 9]\n",
    );
    let c = plan_run_collect(&file, &t.path("nuc"));
    let points = c["tables"]["points"].as_array().expect("points");
    assert_eq!(points.len(), 3);
    for p in points {
        let absorbed = p["absorbed"].as_u64().unwrap();
        assert_eq!(p["lambda"].as_f64().unwrap(), absorbed as f64 / 2.0, "{p}");
        // λ over the decided runs leaves out the undecided ones.
        let undecided = p["undecided"].as_u64().unwrap();
        if undecided < 2 {
            let want = absorbed as f64 / (2 - undecided) as f64;
            assert_eq!(p["lambda_decided"].as_f64(), Some(want), "{p}");
        }
        let r = p["radius"].as_f64().unwrap();
        let area = std::f64::consts::PI * r * r / 400.0;
        assert!(
            (p["area_fraction"].as_f64().unwrap() - area).abs() < 1e-12,
            "{p}"
        );
    }
    // 260 grains in a 20σ box refluidize every nucleus up to 9σ within 150 T here: the
    // data bracket no transition, and the fit says so instead of inventing an R_c.
    assert!(points.iter().all(|p| p["absorbed"] == 0), "{c}");
    // … and the 9σ nucleus (≈ 165 grains) is gone, not lingering: decided, as failures.
    let nine = points.iter().find(|p| p["radius"] == 9.0).expect("R = 9");
    assert_eq!(nine["undecided"], 0, "{nine}");
    let v = &c["tables"]["variants"][0];
    assert!(v["fit"].is_null(), "{v}");
    assert!(v["note"].as_str().unwrap().contains("no transition"), "{v}");
}

/// A grid over the drive amplitude gives ⟨τ⟩(Γ) per variant, each point at the Γ the cell
/// was driven at (bi-parabolic: 32A/T²), in order of Γ, with the experiment's fit or the
/// reason there is none.
#[test]
fn an_amplitude_grid_reports_tau_of_gamma() {
    let t = Scratch::new();
    t.write("box.toml", BOX);
    let file = t.write(
        "gamma.toml",
        "name = \"gamma\"\nprotocol = \"homogeneous\"\nparams = \"box.toml\"\nrealizations = 2\n\
         [settings]\nt_max = 400\n[grid]\nn = [150]\namplitude = [0.08, 0.064, 0.07]\n",
    );
    let c = plan_run_collect(&file, &t.path("gamma"));
    let points = c["tables"]["points"].as_array().expect("points");
    let tg = c["tables"]["tau_of_gamma"]
        .as_array()
        .expect("⟨τ⟩(Γ) table");
    assert_eq!(tg.len(), 1, "{c}");
    let ix: Vec<usize> = tg[0]["points"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i.as_u64().unwrap() as usize)
        .collect();
    let period = std::f64::consts::TAU / 8.56;
    let gammas: Vec<f64> = ix
        .iter()
        .map(|&i| {
            let a = points[i]["point"]["amplitude"].as_f64().unwrap();
            let g = points[i]["gamma"].as_f64().unwrap();
            assert!(
                (g - 32.0 * a / (period * period)).abs() < 1e-12,
                "{}",
                points[i]
            );
            g
        })
        .collect();
    assert_eq!(gammas.len(), 3);
    assert!(gammas.windows(2).all(|w| w[0] < w[1]), "{gammas:?}");
    // Three Γ are too few for three parameters: said, not faked.
    assert!(tg[0]["fits"].is_null(), "{c}");
    assert!(
        tg[0]["note"].as_str().unwrap().contains("at least 4"),
        "{c}"
    );
}

/// A closed-loop campaign runs shakerd on the simulated rig per setpoint and seed and sums
/// what the runs' own summaries (the files shakerd wrote beside their logs) report: the
/// running phase's periods, fluid periods, transitions and refluidizations, with ⟨τ⟩ as
/// fluid periods per transition, and the fit refused, with its reason, on two setpoints.
#[test]
fn a_closed_loop_campaign_sums_the_runs_stages_into_tau_of_gamma() {
    let t = Scratch::new();
    let file = t.write(
        "loop.toml",
        "name = \"loop\"\nprotocol = \"closed-loop\"\nparams = \"sim\"\nrealizations = 2\n\
         [settings]\nduration = 20\n[grid]\n\"control.setpoint\" = [2.9, 2.75]\n",
    );
    let dir = t.path("loop");
    let c = plan_run_collect(&file, &dir);
    let points = c["tables"]["points"].as_array().expect("points");
    assert_eq!(points.len(), 2, "{c}");
    for p in points {
        let setpoint = p["point"]["control.setpoint"].as_f64().unwrap();
        // The summaries of this point's runs, as shakerd wrote them.
        let mut summaries = Vec::new();
        for id in 0..4 {
            let r = result(&dir, id);
            if r["task"]["point"]["control.setpoint"].as_f64() == Some(setpoint) {
                let run = dir.join(format!("runs/task-{id:06}/attempt-0/summary.json"));
                let text = std::fs::read_to_string(&run)
                    .unwrap_or_else(|e| panic!("{}: {e}", run.display()));
                summaries.push(json(&text));
            }
        }
        assert_eq!(summaries.len(), 2, "{p}");
        let sum = |f: &dyn Fn(&Value) -> f64| summaries.iter().map(f).sum::<f64>();
        let periods = sum(&|v| v["stages"]["periods"].as_f64().unwrap());
        let fluid = sum(&|v| {
            let n = v["stages"]["periods"].as_f64().unwrap();
            (n * (1.0 - v["stages"]["absorbing_fraction"].as_f64().unwrap())).round()
        });
        let transitions = sum(&|v| v["stages"]["transitions_to_absorbing"].as_f64().unwrap());
        assert_eq!(p["periods"].as_f64(), Some(periods), "{p}");
        assert_eq!(p["fluid_periods"].as_f64(), Some(fluid), "{p}");
        assert_eq!(p["transitions"].as_f64(), Some(transitions), "{p}");
        let gamma = sum(&|v| v["gamma_mean"].as_f64().unwrap()) / 2.0;
        assert!((p["gamma"].as_f64().unwrap() - gamma).abs() < 1e-12, "{p}");
        // The PID held the setpoint; 20 s at 70 Hz is ≈ 1300 running periods a run.
        assert!((gamma / setpoint - 1.0).abs() < 0.005, "{p}");
        assert!(periods > 2000.0, "{p}");
        if transitions > 0.0 {
            let tau = p["tau"].as_f64().unwrap();
            assert!((tau - fluid / transitions).abs() < 1e-9, "{p}");
            let se = p["tau_std_error"].as_f64().unwrap();
            assert!((se - tau / transitions.sqrt()).abs() < 1e-9, "{p}");
        } else {
            assert!(p["tau"].is_null(), "{p}");
            let bound = p["tau_lower_bound_95"].as_f64().unwrap();
            assert!((bound - fluid / 20f64.ln()).abs() < 1e-9, "{p}");
        }
    }
    // At Γ = 2.9 the rig's grains synchronize within a few hundred periods (sim.toml's
    // calibration): the runs there made transitions.
    let high = points
        .iter()
        .find(|p| p["point"]["control.setpoint"] == 2.9)
        .unwrap();
    assert!(high["transitions"].as_u64().unwrap() >= 1, "{high}");
    let tg = c["tables"]["tau_of_gamma"].as_array().expect("⟨τ⟩(Γ)");
    assert_eq!(tg.len(), 1, "{c}");
    // In order of the Γ measured: 2.75 first, though the grid lists 2.9 first.
    let ix: Vec<u64> = tg[0]["points"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i.as_u64().unwrap())
        .collect();
    let g = |i: u64| points[i as usize]["gamma"].as_f64().unwrap();
    assert_eq!(ix.len(), 2);
    assert!(g(ix[0]) < g(ix[1]), "{c}");
    assert!(tg[0]["fits"].is_null(), "{c}");
    assert!(
        tg[0]["note"].as_str().unwrap().contains("at least 4"),
        "{c}"
    );
    let text = cellsim_ok(&["campaign", "collect", s(&dir)]);
    assert!(
        text.contains("⟨τ⟩ T") && text.contains("control.setpoint=2.9"),
        "{text}"
    );
}

/// The shakerd runs of live processes whose command line names `dir`: their pids.
fn shakerd_pids_under(dir: &std::path::Path) -> Vec<u32> {
    let needle = dir.to_string_lossy().into_owned();
    let Ok(procs) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    procs
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok())
        .filter(|pid| {
            let cmd = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
            let cmd = String::from_utf8_lossy(&cmd);
            let exe = cmd.split('\0').next().unwrap_or("");
            exe.ends_with("shakerd") && cmd.contains(&needle)
        })
        .collect()
}

/// A signal to a closed-loop campaign reaches the shakerd run it started: the run soft-stops
/// with the plant's drive at zero, the campaign exits 75 with no shakerd left running and
/// the task neither done nor failed; run again, it starts over in a new attempt and keeps the
/// first one's log.
#[test]
fn a_stopped_closed_loop_campaign_stops_its_shakerd_run_with_the_drive_off() {
    let t = Scratch::new();
    let duration = 3000.0;
    let file = t.write(
        "stop.toml",
        &format!(
            "name = \"stop\"\nprotocol = \"closed-loop\"\nparams = \"sim\"\n\
             [settings]\nduration = {duration}\n[grid]\n\"control.setpoint\" = [2.29]\n"
        ),
    );
    let dir = t.path("stop");
    cellsim_ok(&["campaign", "plan", s(&file), "--dir", s(&dir)]);
    for attempt in 0..2 {
        let run_dir = dir.join(format!("runs/task-000000/attempt-{attempt}"));
        let mut child = spawn_cellsim(&["campaign", "run", s(&dir)]);
        // shakerd is running once its log has a file in the attempt's folder.
        let mut pids = Vec::new();
        wait_for(
            Duration::from_secs(120),
            "a running shakerd with a log",
            || {
                pids = shakerd_pids_under(&run_dir);
                let logged = std::fs::read_dir(&run_dir).is_ok_and(|d| {
                    d.filter_map(Result::ok)
                        .any(|e| e.path().extension().is_some_and(|x| x == "mcap"))
                });
                !pids.is_empty() && logged
            },
        );
        signal(&child, "TERM");
        let mut status = None;
        wait_for(Duration::from_secs(60), "the campaign's exit", || {
            status = child.try_wait().unwrap();
            status.is_some()
        });
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(status.unwrap().code(), Some(75), "{err}");
        assert!(err.contains("stopped without a checkpoint"), "{err}");
        assert!(
            shakerd_pids_under(&run_dir).is_empty(),
            "shakerd outlived the campaign (pids {pids:?})"
        );
        // What the run itself reported: a soft stop, the plant's drive at zero after it,
        // long before its duration.
        let summary = run_dir.join("summary-stopped.json");
        let sum = json(&std::fs::read_to_string(&summary).expect("the stopped run's summary"));
        let events: Vec<&str> = sum["events"]
            .as_array()
            .unwrap()
            .iter()
            .filter_map(Value::as_str)
            .collect();
        assert!(events.contains(&"stop_requested"), "{events:?}");
        assert_eq!(sum["plant_drive_after_exit_v"].as_f64(), Some(0.0), "{sum}");
        assert!(sum["device_s"].as_f64().unwrap() < duration / 2.0, "{sum}");
        let st = json(&cellsim_ok(&["campaign", "status", s(&dir), "--json"]));
        assert_eq!(st["done"], 0, "{st}");
        assert_eq!(st["failed"], 0, "{st}");
        assert_eq!(st["pending"], 1, "{st}");
    }
    // The second attempt started over beside the first, whose log is still there.
    let first = dir.join("runs/task-000000/attempt-0/summary-stopped.json");
    assert!(first.exists(), "{}", first.display());
}
