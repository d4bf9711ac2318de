#!/usr/bin/env python3
"""Memory over a long run: `shakerd run` on the default plant at 2 x 20 kHz, its resident set
(VmRSS) sampled every --every seconds and printed as it goes, then the growth after the
first minute, the growth rate, and the run's dropped samples and records. #17's target: after
the first minute, < 5 MB of growth over a 1 h paced run, nothing dropped.

Usage (from the repository root, after `cargo build --release -p daemon`):
    python3 daemon/bench/soak_rss.py [--shakerd target/release/shakerd] [--duration 3600]
        [--every 20] [--virtual]
--virtual runs the plant in virtual time (faster than real time: the same device-time
growth in a fraction of the wall time, without the paced source thread).
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from rig20k import ROOT, write_config  # noqa: E402


def rss_kb(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return None


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--shakerd", default=os.path.join(ROOT, "target", "release", "shakerd"))
    ap.add_argument("--duration", type=float, default=3600.0)
    ap.add_argument("--every", type=float, default=20.0)
    ap.add_argument("--virtual", action="store_true")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        cfg = os.path.join(d, "soak.toml")
        write_config(cfg)
        cmd = [a.shakerd, "run", "--duration", str(a.duration), "--json", "--config", cfg,
               "--out", d, "--name", "soak"]
        if not a.virtual:
            cmd.append("--paced")
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        t0 = time.monotonic()
        samples = []
        while proc.poll() is None:
            try:
                r = rss_kb(proc.pid)
            except (OSError, ValueError):
                break
            if r is not None:
                t = time.monotonic() - t0
                samples.append((t, r))
                print(f"{t:8.1f} s  RSS {r / 1024:8.2f} MB", flush=True)
            time.sleep(a.every)
        out, _ = proc.communicate()
        if proc.returncode not in (0, 3):
            sys.exit(f"shakerd exited {proc.returncode}")
        summary = json.loads(out)
    after = [(t, r) for t, r in samples if t >= 60.0]
    report = {
        "paced": not a.virtual,
        "wall_s": summary["wall_s"],
        "device_s": summary["device_s"],
        "rss_max_mb": max(r for _, r in samples) / 1024 if samples else None,
        "dropped_samples": summary["dropped_samples"],
        "dropped_records": summary["dropped_records"],
    }
    if len(after) >= 2:
        (ta, ra), (tb, rb) = after[0], after[-1]
        report["rss_at_first_minute_mb"] = ra / 1024
        report["rss_at_end_mb"] = rb / 1024
        report["growth_after_first_minute_mb"] = (rb - ra) / 1024
        report["growth_kb_per_wall_s"] = (rb - ra) / (tb - ta)
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
