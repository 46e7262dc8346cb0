#!/usr/bin/env python3
"""Decoding every message of a log: m7.Log (the Rust reader) against the pure-Python `mcap`
reader doing the same work on the same file, side by side in one run (issue 22's ratio).

The same work: open the file and turn every message of every m7 channel (the data: truth,
estimates, tracks, decisions, MAVLink, ...) into a NumPy structured array per topic (m7.schema's
dtype). The Foxglove mirrors (`/viz/...`, `/tf`: JSON of the same data) are left out on both
sides: decoding them is json.loads message by message whoever reads the bytes (16.9 s for the
73 185 of a 10-minute default-profile log here, against 3.8 s for the rest). The pure-Python
side takes the fastest route it has: per topic, the payloads joined and viewed through the
dtype once (not decoded message by message). Each side runs N times, alternating; the medians
and their ratio are printed.

    m7 sim --no-render --duration 600 --log /tmp/s600.mcap
    python3 python/benchmarks/bench_log.py /tmp/s600.mcap [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from mcap.reader import make_reader

import m7
from m7.schema import dtype


def with_m7(path: str) -> int:
    log = m7.Log(path)
    topics = [c["topic"] for c in log.channels if _data(c["topic"], c["message_encoding"])]
    log.read(topics)
    return sum(len(log[t]) for t in topics)


def _data(topic: str, encoding: str) -> bool:
    return encoding == "m7-reprc" and not topic.startswith("camera/")


def with_mcap(path: str) -> int:
    parts: dict[str, list[bytes]] = {}
    schemas: dict[str, bytes] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        s = reader.get_summary()
        topics = [c.topic for c in s.channels.values() if _data(c.topic, c.message_encoding)]
        for schema, channel, message in reader.iter_messages(topics=topics):
            parts.setdefault(channel.topic, []).append(message.data)
            schemas[channel.topic] = schema.data
    return sum(len(np.frombuffer(b"".join(p), dtype=dtype(schemas[t]))) for t, p in parts.items())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log")
    ap.add_argument("--repeats", type=int, default=5)
    a = ap.parse_args()
    times = {"m7.Log": [], "mcap (pure Python)": []}
    counts = {}
    for _ in range(a.repeats):
        for name, fn in (("m7.Log", with_m7), ("mcap (pure Python)", with_mcap)):
            t = time.perf_counter()
            counts[name] = fn(a.log)
            times[name].append(time.perf_counter() - t)
    if len(set(counts.values())) != 1:
        print(f"the two decoded different message counts: {counts}")
        return 1
    med = {k: statistics.median(v) for k, v in times.items()}
    for k, v in times.items():
        print(f"{k:20s} median {med[k] * 1e3:8.1f} ms  ({', '.join(f'{x * 1e3:.1f}' for x in v)})")
    print(f"{counts['m7.Log']} messages; ratio {med['mcap (pure Python)'] / med['m7.Log']:.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
