"""The benchmarks' rig: configs/sim.toml with the DAQ at 2 x 20 kHz (anti-alias filter scaled
with it), plus extra TOML tables."""

import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def write_config(path, extra=""):
    text = open(os.path.join(ROOT, "configs", "sim.toml")).read()
    for old, new in (
        ("sample_rate_hz = 10240.0", "sample_rate_hz = 20000.0"),
        ("antialias_cutoff_hz = 4096.0", "antialias_cutoff_hz = 8000.0"),
    ):
        if old not in text:
            sys.exit(f"configs/sim.toml has no `{old}` to change")
        text = text.replace(old, new)
    with open(path, "w") as f:
        f.write(text + extra)
