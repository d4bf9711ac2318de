//! `cellsim campaign run --executor slurm` against a real Slurm (the one-node cluster that
//! `.ci/slurm/start.sh` brings up; `SLURM_CONF` must point at it): a campaign of six tasks
//! with an array throttle of 2, two tasks that fail (more grains than the box holds), and
//! one sent USR1 while it runs (what Slurm sends before a time limit), which checkpoints,
//! is requeued and resumes. Its collected results must equal those of `--executor local`
//! bit for bit, and running the executor again must submit only the failed tasks.
//!
//! Without Slurm the test says so and passes, unless `SHAKERD_REQUIRE_SLURM` is set (CI sets
//! it), in which case a missing cluster is a failure.

mod campaign_util;

use std::process::Command;
use std::time::Duration;

use campaign_util::*;
use serde_json::Value;

/// Whether a Slurm cluster answers; panics when one is required and none does.
fn slurm_is_up() -> bool {
    let out = Command::new("sinfo").args(["-h", "-o", "%T"]).output();
    let up = matches!(&out, Ok(o) if o.status.success());
    if !up && std::env::var_os("SHAKERD_REQUIRE_SLURM").is_some() {
        panic!("SHAKERD_REQUIRE_SLURM is set but `sinfo` does not answer: {out:?}");
    }
    if !up {
        eprintln!("no Slurm cluster answers (`sinfo`): skipping the Slurm campaign test");
    }
    up
}

const CAMPAIGN: &str = r#"
name = "slurm-ci"
protocol = "homogeneous"
params = "box.toml"
realizations = 2
seed = 1
[settings]
t_max = 4000
[grid]
# 150 grains absorb within ~200 T; 260 stay fluid to t_max (a few seconds); 2000 do not fit.
n = [150, 260, 2000]
[resources]
checkpoint_every = 50
time_limit = "10:00"
"#;

fn status(dir: &std::path::Path) -> Value {
    json(&cellsim_ok(&["campaign", "status", s(dir), "--json"]))
}

#[test]
fn a_slurm_campaign_with_failures_and_a_preempted_task_collects_what_local_gives() {
    if !slurm_is_up() {
        return;
    }
    let t = Scratch::new();
    t.write("box.toml", "lx = 20.0\nly = 20.0\n");
    let file = t.write("slurm.toml", CAMPAIGN);
    let (sl, lo) = (t.path("slurm"), t.path("local"));
    for d in [&sl, &lo] {
        cellsim_ok(&["campaign", "plan", s(&file), "--dir", s(d)]);
    }
    let out = cellsim_ok(&[
        "campaign",
        "run",
        s(&sl),
        "--executor",
        "slurm",
        "--array-limit",
        "2",
    ]);
    assert!(out.contains("6 submitted now"), "{out}");
    let jobs = std::fs::read_to_string(sl.join("slurm/jobs.jsonl")).unwrap();
    let job: Value = json(jobs.lines().next().unwrap());
    let job_id = job["job_id"].as_str().unwrap().to_string();

    // Task 2 (260 grains) running with a checkpoint on disk: send it USR1 as Slurm would
    // before a time limit. `timeout`: Slurm 22.05's scancel re-sends a signal for a minute
    // while the array still has tasks that never started (the first delivery is at once).
    let ckpt = sl.join("checkpoints/task-000002.ckpt");
    wait_for(Duration::from_secs(180), "checkpoint of task 2", || {
        ckpt.exists() && status(&sl)["not_done"]["2"]["state"] == "running"
    });
    let sent = Command::new("timeout")
        .args([
            "3",
            "scancel",
            "--batch",
            "--signal=USR1",
            &format!("{job_id}_2"),
        ])
        .status()
        .expect("running scancel");
    // 124: `timeout` ended a scancel that was still retrying after delivering.
    assert!(
        sent.success() || sent.code() == Some(124),
        "scancel: {sent}"
    );

    wait_for(Duration::from_secs(300), "the end of every task", || {
        let st = status(&sl);
        st["done"].as_u64().unwrap_or(0) + st["failed"].as_u64().unwrap_or(0) == 6
            && st["running"] == 0
            && st["queued"] == 0
    });
    let st = status(&sl);
    assert_eq!(st["done"], 4, "{st}");
    for id in ["4", "5"] {
        let reason = st["not_done"][id]["reason"].as_str().unwrap_or("");
        assert!(reason.contains("do not fit"), "task {id}: {st}");
    }
    let r2 = result(&sl, 2);
    let resumed = r2["provenance"]["resumed_from"].as_u64();
    assert!(
        resumed.is_some_and(|p| p > 0),
        "task 2 did not resume: {r2}"
    );
    assert!(r2["provenance"]["slurm_job"]
        .as_str()
        .is_some_and(|j| j.ends_with("_2")));
    let log = std::fs::read_to_string(sl.join(format!("slurm/{job_id}_2.err"))).unwrap();
    assert!(
        log.contains("restart 0") && log.contains("requeueing") && log.contains("restart 1"),
        "{log}"
    );

    // The same campaign on this machine: the same results, bit for bit.
    let e = cellsim_err(&[
        "campaign",
        "run",
        s(&lo),
        "--executor",
        "local",
        "--jobs",
        "2",
    ]);
    assert!(e.contains("task 4 failed"), "{e}");
    let collect = |d: &std::path::Path| -> Value {
        json(&cellsim_ok(&["campaign", "collect", s(d), "--json"]))
    };
    let (a, b) = (collect(&sl), collect(&lo));
    assert_eq!(a["tables"], b["tables"], "slurm and local tables differ");
    assert_eq!(a["missing"], b["missing"]);
    for id in 0..4 {
        assert_eq!(
            result(&sl, id)["output"],
            result(&lo, id)["output"],
            "task {id}"
        );
    }

    // Again: only the failed tasks are submitted.
    let out = cellsim_ok(&[
        "campaign",
        "run",
        s(&sl),
        "--executor",
        "slurm",
        "--dry-run",
    ]);
    assert!(
        out.contains("4 done") && out.contains("2 to submit"),
        "{out}"
    );
    let script = out
        .lines()
        .find_map(|l| l.strip_prefix("wrote "))
        .and_then(|l| l.split(" (").next())
        .expect("a script path");
    let text = std::fs::read_to_string(script).unwrap();
    assert!(text.contains("#SBATCH --array=4-5\n"), "{text}");
}
