#!/usr/bin/env python3
"""Parse a Prometheus text exposition (stdin) with the Prometheus project's own Python
parser and print {sample name: value} as JSON (histogram buckets as NAME{le=...})."""

import json
import sys

from prometheus_client.parser import text_string_to_metric_families

out = {}
for family in text_string_to_metric_families(sys.stdin.read()):
    for s in family.samples:
        key = s.name
        extra = {k: v for k, v in s.labels.items()}
        if extra:
            key += "{" + ",".join(f"{k}={v}" for k, v in sorted(extra.items())) + "}"
        out[key] = s.value
print(json.dumps(out))
