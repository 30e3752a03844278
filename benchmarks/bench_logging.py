"""Cost of MCAP logging on top of the closed loop, and of the JSON encoding.

Run: ``python benchmarks/bench_logging.py [--duration 0.5]``.  Prints, side by
side in one process, the wall time of the same fast-apply segment with and
without the MCAP sink and their ratio, and the per-sample cost of encoding the
eight messages as JSON against packing the same numbers as raw little-endian
doubles (a lower bound for any binary encoding such as protobuf).
"""

from __future__ import annotations

import argparse
import json
import struct
import tempfile
import time
from pathlib import Path

from bbw_mj.feel_profile import load_feel_profile
from bbw_mj.mcap_log import TOPICS, McapSink
from bbw_mj.params import load_testbed
from bbw_mj.scenarios import BUILTIN
from bbw_mj.sim import CHANNELS, simulate
from controllers.feedback_linearization import FeedbackLinearizingController


def run(duration, sinks):
    tb = load_testbed()
    t0 = time.perf_counter()
    simulate(tb, load_feel_profile("conventional"), BUILTIN["fast-apply"],
             FeedbackLinearizingController(tb, 1e-4), duration=duration, sinks=sinks,
             record=False)
    return time.perf_counter() - t0


def encoding_cost(n=20000):
    values = {name: 0.123456789 * (i + 1) for i, name in enumerate(CHANNELS)}
    fmt = {t: struct.Struct("<" + "d" * (len(f) + 1)) for t, f in TOPICS.items()}
    t0 = time.perf_counter()
    for _ in range(n):
        for fields in TOPICS.values():
            json.dumps({"time": 0.1, **{f: values[f] for f in fields}}).encode()
    t_json = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for _ in range(n):
        for topic, fields in TOPICS.items():
            fmt[topic].pack(0.1, *[values[f] for f in fields])
    t_bin = (time.perf_counter() - t0) / n
    return t_json, t_bin


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=0.5)
    args = ap.parse_args()
    run(0.02, [])  # warm-up (imports, caches)
    bare = run(args.duration, [])
    with tempfile.TemporaryDirectory() as tmp:
        sink = McapSink(Path(tmp) / "b.mcap", units=CHANNELS, attachments={}, metadata={})
        logged = run(args.duration, [sink])
        size = (Path(tmp) / "b.mcap").stat().st_size
    t_json, t_bin = encoding_cost()
    samples = args.duration / 1e-4
    print(f"fast-apply, first {args.duration:g} s, 10 kHz control, default physics step")
    print(f"  closed loop, no log       {bare:8.3f} s wall  ({bare / args.duration:6.2f} s per sim-s)")
    print(f"  closed loop + MCAP log    {logged:8.3f} s wall  ({logged / args.duration:6.2f} s per sim-s)")
    print(f"  logging cost ratio        {logged / bare:8.3f}  (target <= 1.30)")
    print(f"  log size                  {size / 1e6:8.2f} MB  ({size / samples:.0f} B per sample)")
    print(f"  encode 7 topics per sample: JSON {t_json * 1e6:6.2f} us, raw doubles {t_bin * 1e6:6.2f} us"
          f"  (loop cost per sample {bare / samples * 1e6:7.1f} us)")


if __name__ == "__main__":
    main()
