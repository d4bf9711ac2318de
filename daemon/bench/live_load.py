#!/usr/bin/env python3
"""The live view's cost: two paced runs of the default plant at 2 x 20 kHz, the same seed and
length, one without the live view and one with 2 Foxglove clients (every channel subscribed)
and 2 dashboard event streams connected throughout. Prints, for each run, the process's CPU
as a share of one core, dropped samples and records, and the control latency; for the live
run also the CPU of the live view's thread and what each client received. The difference of
the two CPU shares is what the live view costs (its thread, plus the recorder's hand-off).

Usage (from the repository root, after `cargo build --release -p daemon`):
    python3 daemon/bench/live_load.py [--shakerd target/release/shakerd] [--duration 60]
Needs python3 with websockets, jsonschema and protobuf (the test client's imports).
"""

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, os.path.join(ROOT, "tests", "shakerd"))
from live_foxglove import Client  # noqa: E402  (the test's protocol client)
sys.path.insert(0, HERE)
from rig20k import write_config  # noqa: E402

LIVE = "\n[live]\nenabled = true\nfoxglove_port = 0\nhttp_port = 0\n"


def thread_cpu_s(pid, name):
    """CPU seconds of the process's threads called `name`."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            stat = open(f"/proc/{pid}/task/{tid}/stat").read()
        except FileNotFoundError:
            continue
        comm = stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2 :].split()
        if comm == name:
            total += (int(fields[11]) + int(fields[12])) / tick
    return total


def status(shakerd, sock):
    out = subprocess.run([shakerd, "ctl", "--socket", sock, "status"], capture_output=True, text=True)
    return json.loads(out.stdout) if out.returncode == 0 else None


def run(shakerd, duration, live, seed_dir):
    cfg = os.path.join(seed_dir, f"live-{live}.toml")
    write_config(cfg, LIVE if live else "")
    sock = os.path.join(seed_dir, f"s-{live}.sock")
    cmd = [shakerd, "run", "--paced", "--duration", str(duration), "--json", "--config", cfg,
           "--out", seed_dir, "--name", f"bench-live-{live}", "--socket", sock]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    received = {}
    threads = []
    stop = threading.Event()
    live_cpu = None
    if live:
        t_end = time.monotonic() + 60
        st = None
        while time.monotonic() < t_end:
            st = status(shakerd, sock)
            if st and st.get("live"):
                break
            time.sleep(0.1)
        if not st or not st.get("live"):
            proc.kill()
            sys.exit("the live run never reported its live view")
        fox, dash = st["live"]["foxglove_url"], st["live"]["dashboard_url"]

        def foxglove(k):
            with contextlib.ExitStack() as stack:
                c = Client(stack, fox)
                c.pump(lambda: len(c.channels) >= 5, 10, "the channels")
                c.subscribe_all()
                n = 0
                while not stop.is_set():
                    try:
                        c.handle(c.ws.recv(timeout=1))
                        n += 1
                    except TimeoutError:
                        pass
                    except Exception:
                        break
                    if len(c.messages) > 1000:
                        c.messages.clear()
                received[f"foxglove-{k}"] = n

        def page(k):
            n = 0
            try:
                with urllib.request.urlopen(dash + "api/stream", timeout=10) as r:
                    for line in r:
                        if line.startswith(b"event:"):
                            n += 1
                        if stop.is_set():
                            break
            except Exception:
                pass
            received[f"page-{k}"] = n

        for k in range(2):
            threads.append(threading.Thread(target=foxglove, args=(k,), daemon=True))
            threads.append(threading.Thread(target=page, args=(k,), daemon=True))
        def sampler():
            # The live thread's CPU so far, until the process is gone.
            nonlocal live_cpu
            while proc.poll() is None:
                with contextlib.suppress(OSError, ValueError):
                    live_cpu = thread_cpu_s(proc.pid, "live")
                time.sleep(0.25)

        threads.append(threading.Thread(target=sampler, daemon=True))
        for t in threads:
            t.start()
    out, _ = proc.communicate(timeout=duration * 3 + 120)
    if live:
        stop.set()
        for t in threads:
            t.join(timeout=5)
    summary = json.loads(out)
    res = {
        "live": live,
        "cpu_percent_of_one_core": 100.0 * summary["cpu_s"] / summary["wall_s"],
        "wall_s": summary["wall_s"],
        "dropped_samples": summary["dropped_samples"],
        "dropped_records": summary["dropped_records"],
        "latency_p99_ms": 1e3 * summary["latency_p99_s"],
        "host_latency_p99_ms": 1e3 * summary["host_latency_p99_s"],
        "sample_rate_hz": summary["sample_rate_hz"],
    }
    if live:
        res["received"] = received
        res["live_thread_cpu_s"] = live_cpu
        res["live_thread_percent_of_one_core"] = 100.0 * (live_cpu or 0.0) / summary["wall_s"]
    return res


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--shakerd", default=os.path.join(ROOT, "target", "release", "shakerd"))
    ap.add_argument("--duration", type=float, default=60.0)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        base = run(a.shakerd, a.duration, False, d)
        live = run(a.shakerd, a.duration, True, d)
    report = {
        "without_live": base,
        "with_live_2_foxglove_2_pages": live,
        "live_view_cost_percent_of_one_core": live["cpu_percent_of_one_core"] - base["cpu_percent_of_one_core"],
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
