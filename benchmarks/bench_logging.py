"""Cost of MCAP logging on top of the closed loop, and why the samples are CDR.

Run: ``python benchmarks/bench_logging.py [--duration 0.5] [--repeat 3]``.  Prints, side by
side in one process, the wall time of the same fast-apply segment with and
without the MCAP sink and their ratio, the log size, and the per-sample cost of
encoding the seven channel groups as JSON (the former layout, one message per
group) against packing them as one CDR message (the present layout, what
``McapSink`` writes).
"""

from __future__ import annotations

import argparse
import json
import struct
import tempfile
import time
from pathlib import Path

from bbw_mj.feel.profile import load_feel_profile
from bbw_mj.logs.mcap import CDR_LE, McapSink
from bbw_mj.loop.channels import CHANNELS

TOPICS = CHANNELS.groups
from bbw_mj.loop.simulate import simulate
from bbw_mj.params.scenarios import BUILTIN
from bbw_mj.params.testbed import load_testbed
from bbw_mj.controllers.feedback_linearization import FeedbackLinearizingController


def run(duration, sinks):
    tb = load_testbed()
    t0 = time.perf_counter()
    simulate(tb, load_feel_profile("conventional"), BUILTIN["fast-apply"],
             FeedbackLinearizingController(tb, 1e-4), duration=duration, sinks=sinks,
             record=False)
    return time.perf_counter() - t0


def encoding_cost(n=20000):
    """µs per sample: seven JSON messages (former layout) vs one CDR /sample message."""
    values = {name: 0.123456789 * (i + 1) for i, name in enumerate(CHANNELS)}
    order = [f for fields in TOPICS.values() for f in fields]
    sample = struct.Struct(f"<{1 + len(order)}d")
    t0 = time.perf_counter()
    for _ in range(n):
        for fields in TOPICS.values():
            json.dumps({"time": 0.1, **{f: values[f] for f in fields}}).encode()
    t_json = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for _ in range(n):
        CDR_LE + sample.pack(0.1, *[values[f] for f in order])
    t_cdr = (time.perf_counter() - t0) / n
    return t_json, t_cdr


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=0.5)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    run(0.02, [])  # warm-up (imports, caches)
    bares, loggeds = [], []
    for _ in range(args.repeat):         # interleaved; the least disturbed of each counts
        bares.append(run(args.duration, []))
        with tempfile.TemporaryDirectory() as tmp:
            sink = McapSink(Path(tmp) / "b.mcap", units=CHANNELS, attachments={}, metadata={})
            loggeds.append(run(args.duration, [sink]))
            size = (Path(tmp) / "b.mcap").stat().st_size
    bare, logged = min(bares), min(loggeds)
    t_json, t_cdr = encoding_cost()
    samples = args.duration / 1e-4
    print(f"fast-apply, first {args.duration:g} s, 10 kHz control, default physics step")
    print(f"  closed loop, no log       {bare:8.3f} s wall  ({bare / args.duration:6.2f} s per sim-s)")
    print(f"  closed loop + MCAP log    {logged:8.3f} s wall  ({logged / args.duration:6.2f} s per sim-s)")
    print(f"  logging cost ratio        {logged / bare:8.3f}  (target <= 1.30)")
    print(f"  log size                  {size / 1e6:8.2f} MB  ({size / samples:.0f} B per sample)")
    print(f"  encode the 7 groups per sample: 7 JSON messages {t_json * 1e6:6.2f} us, one CDR "
          f"message {t_cdr * 1e6:5.2f} us  (loop cost per sample {bare / samples * 1e6:7.1f} us)")


if __name__ == "__main__":
    main()
