//! The campaign engine's own cost, through `cellsim campaign` as a user runs it, on tasks
//! whose MD is negligible (4 grains, one period): `plan` of 1000 tasks, the overhead of one
//! `campaign task` process besides the protocol (process wall time minus the protocol's
//! time recorded in the result), the local executor's throughput, and `collect` over 10 000
//! result files. Targets (issue "campaigns"): overhead < 0.5 s a task, plan of 1000 < 1 s,
//! collect of 10 000 < 2 s.
//!
//! `cargo build --release -p sim-plant --bin cellsim &&
//!  cargo run --release -p sim-plant --example campaign_bench [-- --json]`
//! (uses the `cellsim` beside the example's folder, or `$CELLSIM`).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

fn cellsim() -> PathBuf {
    if let Some(p) = std::env::var_os("CELLSIM") {
        return PathBuf::from(p);
    }
    let exe = std::env::current_exe().expect("this program's path");
    // target/release/examples/campaign_bench → target/release/cellsim
    exe.parent()
        .and_then(Path::parent)
        .map(|d| d.join("cellsim"))
        .expect("a target folder")
}

/// Run cellsim; panic with its stderr on failure; (stdout, wall s).
fn run(args: &[&str]) -> (String, f64) {
    let t = Instant::now();
    let out = Command::new(cellsim())
        .args(args)
        .output()
        .expect("running cellsim (build it first: cargo build --release -p sim-plant)");
    let wall = t.elapsed().as_secs_f64();
    assert!(
        out.status.success(),
        "cellsim {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    (String::from_utf8_lossy(&out.stdout).into_owned(), wall)
}

fn campaign(dir: &Path, name: &str, grid: &str) -> PathBuf {
    let f = dir.join(format!("{name}.toml"));
    std::fs::write(
        &f,
        format!(
            "name = \"{name}\"\nprotocol = \"homogeneous\"\nparams = \"tiny.toml\"\n\
             realizations = 8\n[settings]\nt_max = 1\n[grid]\n{grid}\n"
        ),
    )
    .expect("writing the campaign file");
    f
}

fn main() {
    let json = std::env::args().any(|a| a == "--json");
    let tmp = std::env::temp_dir().join(format!("campaign-bench-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).expect("a scratch folder");
    std::fs::write(tmp.join("tiny.toml"), "n = 4\nlx = 10.0\nly = 10.0\n").expect("params");
    let s = |p: &Path| p.to_string_lossy().into_owned();

    // plan: 125 points × 8 realizations.
    let f1 = campaign(&tmp, "plan1000", "initial_speed = \"0.004:0.5:0.004\"");
    let d1 = tmp.join("d1000");
    let (out, plan_1000_s) = run(&["campaign", "plan", &s(&f1), "--dir", &s(&d1)]);
    assert!(out.contains("planned 1000 tasks"), "{out}");

    // One process per task, as a Slurm array task runs it.
    let mut overheads = Vec::new();
    for id in 0..20 {
        let (_, wall) = run(&["campaign", "task", &s(&d1), &id.to_string()]);
        let text = std::fs::read_to_string(d1.join(format!("results/task-{id:06}.json")))
            .expect("the task's result");
        let r: serde_json::Value = serde_json::from_str(&text).expect("a JSON result");
        let protocol = r["provenance"]["protocol_s"].as_f64().unwrap_or(0.0);
        overheads.push(wall - protocol);
    }
    let overhead_mean = overheads.iter().sum::<f64>() / overheads.len() as f64;
    let overhead_max = overheads.iter().cloned().fold(0.0, f64::max);

    // 10 000 results: 1250 points × 8, run by the local executor, then collected.
    let f2 = campaign(
        &tmp,
        "collect10000",
        "initial_speed = \"0.0004:0.5:0.0004\"",
    );
    let d2 = tmp.join("d10000");
    run(&["campaign", "plan", &s(&f2), "--dir", &s(&d2)]);
    let (_, local_s) = run(&["campaign", "run", &s(&d2), "--executor", "local"]);
    let (out, collect_10000_s) = run(&["campaign", "collect", &s(&d2), "--json"]);
    let c: serde_json::Value = serde_json::from_str(&out).expect("collect's JSON");
    assert_eq!(c["results"], 10000, "not every task has a result");

    let report = serde_json::json!({
        "plan_1000_tasks_s": plan_1000_s,
        "task_overhead_mean_s": overhead_mean,
        "task_overhead_max_s": overhead_max,
        "local_10000_tasks_s": local_s,
        "local_tasks_per_s": 10000.0 / local_s,
        "collect_10000_results_s": collect_10000_s,
        "targets": {"task_overhead_s": 0.5, "plan_1000_tasks_s": 1.0, "collect_10000_results_s": 2.0},
    });
    if json {
        println!("{report}");
    } else {
        println!("plan of 1000 tasks: {plan_1000_s:.3} s (target < 1 s)");
        println!(
            "overhead of one task process: mean {overhead_mean:.3} s, max {overhead_max:.3} s (target < 0.5 s)"
        );
        println!(
            "local executor: 10 000 tasks in {local_s:.1} s ({:.0} tasks/s)",
            10000.0 / local_s
        );
        println!("collect over 10 000 results: {collect_10000_s:.3} s (target < 2 s)");
    }
    let _ = std::fs::remove_dir_all(&tmp);
}
