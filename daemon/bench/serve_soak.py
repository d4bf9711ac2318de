#!/usr/bin/env python3
"""Memory over many queued runs: `shakerd serve` (default: the plant at 2 x 20 kHz of
rig20k.py), --runs runs of --duration device seconds queued at once on its control socket,
the service's resident set (VmRSS) sampled every --every seconds while they run one after the
other. Prints a table of the runs (ending, drops, the RSS when each ended) and a JSON summary:
the RSS idle, after the first run, at the first minute and at the end, the growth, the
endings, the dropped samples and records summed over the runs' summaries, and the wall time.
What a service must show (#17): no growth from run to run, nothing dropped, every run
`completed`.

Usage (from the repository root, after `cargo build --release -p daemon`):
    python3 daemon/bench/serve_soak.py [--shakerd target/release/shakerd] [--runs 20]
        [--duration 60] [--paced] [--config rig20k|embedded|FILE] [--every 5] [--json]
--shakerd defaults to $SHAKERD, else target/release/shakerd. --config rig20k (the default)
is configs/sim.toml at 2 x 20 kHz, embedded the binary's embedded default (configs/sim.toml
as built), anything else a config file. Without --paced the plant runs in virtual time (as
the config says). --json prints only the JSON summary, with each run and every RSS sample (the progress goes to
stderr always).
"""

import argparse
import collections
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from rig20k import ROOT, write_config  # noqa: E402


def proc_status_kb(pid, key):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    return None


def ask(sock, req, timeout=10.0):
    """One request line on the control socket, the reply line as JSON."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout)
        s.connect(sock)
        s.sendall((json.dumps(req) + "\n").encode())
        buf = b""
        while not buf.endswith(b"\n"):
            chunk = s.recv(1 << 16)
            if not chunk:
                break
            buf += chunk
    return json.loads(buf)


def log(msg):
    print(msg, file=sys.stderr, flush=True)


def load1():
    with open("/proc/loadavg") as f:
        return float(f.read().split()[0])


def mb(kb):
    return None if kb is None else kb / 1024


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--shakerd", default=os.environ.get(
        "SHAKERD", os.path.join(ROOT, "target", "release", "shakerd")))
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--duration", type=float, default=60.0, help="per run, device s")
    ap.add_argument("--paced", action="store_true")
    ap.add_argument("--config", default="rig20k", help="rig20k, embedded or a config file")
    ap.add_argument("--every", type=float, default=5.0, help="RSS sampling period, s")
    ap.add_argument("--timeout", type=float, default=None,
                    help="wall s for all the runs (default runs x (2 x duration + 120))")
    ap.add_argument("--json", action="store_true", help="print only the JSON summary")
    a = ap.parse_args()
    timeout = a.timeout if a.timeout is not None else a.runs * (2 * a.duration + 120)

    with tempfile.TemporaryDirectory(prefix="serve-soak-") as d:
        cmd = [a.shakerd, "serve", "--socket", os.path.join(d, "s.sock"),
               "--out", os.path.join(d, "runs")]
        if a.config == "rig20k":
            cfg = os.path.join(d, "soak.toml")
            write_config(cfg)
            cmd += ["--config", cfg]
        elif a.config != "embedded":
            cmd += ["--config", a.config]
        if a.paced:
            cmd.append("--paced")
        sock = cmd[cmd.index("--socket") + 1]
        errlog = open(os.path.join(d, "serve.log"), "w+")
        t0 = time.monotonic()
        proc = subprocess.Popen(cmd, stdout=errlog, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)

        def fail(why):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            errlog.seek(0)
            tail = errlog.read()[-4000:]
            sys.exit(f"serve_soak: {why}\n--- shakerd serve's output (tail) ---\n{tail}")

        # Up: the socket answers.
        while True:
            if proc.poll() is not None:
                fail(f"shakerd serve exited {proc.returncode} before its socket answered")
            try:
                if ask(sock, {"cmd": "status"}).get("ok"):
                    break
            except (OSError, ValueError):
                pass
            if time.monotonic() - t0 > 30:
                fail("the socket did not answer within 30 s")
            time.sleep(0.05)
        rss_idle = proc_status_kb(proc.pid, "VmRSS")

        protocol = f'name = "soak"\nduration_s = {a.duration}\n'
        ids = []
        for _ in range(a.runs):
            r = ask(sock, {"cmd": "queue", "protocol": protocol})
            if not r.get("ok"):
                fail(f"queue refused: {r}")
            ids.append(r["id"])
        t_queued = time.monotonic()
        log(f"{len(ids)} runs of {a.duration:g} s queued ({'paced' if a.paced else 'virtual time'}"
            f", config {a.config}); RSS idle {mb(rss_idle):.2f} MB")

        samples = []        # (wall s since queueing, RSS kB)
        loads = []          # the 1-min load average at each sample (a shared machine?)
        rss_at_end = {}     # run id -> RSS kB when `list` first showed it finished
        finished = {}
        next_sample = 0.0
        while True:
            now = time.monotonic()
            t = now - t_queued
            if proc.poll() is not None:
                fail(f"shakerd serve exited {proc.returncode} with runs outstanding")
            try:
                rss = proc_status_kb(proc.pid, "VmRSS")
                lst = ask(sock, {"cmd": "list"})
            except (OSError, ValueError) as e:
                fail(f"sampling failed: {e}")
            for f in lst.get("finished", []):
                if f["id"] in ids and f["id"] not in finished:
                    finished[f["id"]] = f
                    rss_at_end[f["id"]] = rss
                    s = f.get("summary") or {}
                    log(f"{t:8.1f} s  run {f['id']:>3} {f['ending']:<10} device "
                        f"{s.get('device_s', 0):7.1f} s  RSS {mb(rss):8.2f} MB")
            if t >= next_sample:
                samples.append((t, rss))
                loads.append(load1())
                next_sample += a.every
                if not finished or len(samples) % 12 == 0:
                    log(f"{t:8.1f} s  RSS {mb(rss):8.2f} MB  ({len(finished)}/{len(ids)} done)")
            if len(finished) == len(ids):
                samples.append((t, rss))
                break
            if t > timeout:
                fail(f"{len(ids) - len(finished)} runs not finished within {timeout:.0f} s")
            time.sleep(min(1.0, a.every))
        wall_s = time.monotonic() - t_queued
        rss_end = samples[-1][1]
        hwm = proc_status_kb(proc.pid, "VmHWM")
        proc.send_signal(signal.SIGTERM)
        try:
            code = proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            fail("shakerd serve did not exit within 60 s of SIGTERM")
        errlog.close()

    runs = []
    for i in ids:
        f = finished[i]
        s = f.get("summary") or {}
        runs.append({
            "id": i,
            "name": f["name"],
            "ending": f["ending"],
            "message": f.get("message"),
            "device_s": s.get("device_s"),
            "wall_s": s.get("wall_s"),
            "dropped_samples": s.get("dropped_samples", 0),
            "dropped_records": s.get("dropped_records", 0),
            "recorder_mb": (s.get("recorder") or {}).get("bytes", 0) / 1e6,
            "rss_at_end_mb": mb(rss_at_end[i]),
        })
        if f["ending"] != "completed":
            runs[-1]["ending_fault"] = s.get("ending_fault")
            runs[-1]["events"] = s.get("events")
    first_min = next(((t, r) for t, r in samples if t >= 60.0), None)
    rss_first = rss_at_end[ids[0]]
    report = {
        "shakerd": a.shakerd,
        "config": a.config,
        "paced": a.paced,
        "runs": len(ids),
        "duration_s": a.duration,
        "wall_s": wall_s,
        "device_s": sum(r["device_s"] or 0.0 for r in runs),
        "samples": len(samples),
        "rss_idle_mb": mb(rss_idle),
        "rss_after_first_run_mb": mb(rss_first),
        "rss_at_first_minute_mb": mb(first_min[1]) if first_min else None,
        "rss_end_mb": mb(rss_end),
        "rss_max_mb": mb(max(r for _, r in samples)),
        "rss_hwm_mb": mb(hwm),
        "growth_after_first_run_mb": mb(rss_end - rss_first),
        "growth_after_first_minute_mb": mb(rss_end - first_min[1]) if first_min else None,
        "growth_per_run_kb": ((rss_at_end[ids[-1]] - rss_first) / (len(ids) - 1)
                              if len(ids) > 1 else None),
        "endings": dict(collections.Counter(r["ending"] for r in runs)),
        "dropped_samples": sum(r["dropped_samples"] for r in runs),
        "dropped_records": sum(r["dropped_records"] for r in runs),
        "recorder_mb": sum(r["recorder_mb"] for r in runs),
        "load1_max": max(loads),
        "serve_exit": code,
        "per_run": runs,
        "rss_samples_mb": [[round(t, 1), mb(r)] for t, r in samples],
    }
    if not a.json:
        print(f"{'id':>3}  {'name':<10} {'ending':<10} {'device s':>9} {'wall s':>8} "
              f"{'drop smp':>8} {'drop rec':>8} {'MCAP MB':>8} {'RSS MB':>8}")
        for r in runs:
            print(f"{r['id']:>3}  {r['name']:<10} {r['ending']:<10} {r['device_s'] or 0:9.1f} "
                  f"{r['wall_s'] or 0:8.1f} {r['dropped_samples']:8d} {r['dropped_records']:8d} "
                  f"{r['recorder_mb']:8.1f} {r['rss_at_end_mb']:8.2f}")
        for r in runs:
            if r["ending"] != "completed":
                print(f"run {r['id']} {r['ending']}: {r['message']} (events: "
                      f"{', '.join(r['events'] or [])})")
    full = ("per_run", "rss_samples_mb")
    print(json.dumps({k: v for k, v in report.items() if a.json or k not in full}, indent=2))
    if code != 0:
        sys.exit(f"shakerd serve exited {code}")


if __name__ == "__main__":
    main()
