"""Cost of the log's 3D channels (/tf, /scene/rig, /scene/state): run time and log size.

Run: ``python benchmarks/bench_scene.py [--duration S] [--rate HZ] [--repeat 3]``.  Runs
the default ``bbw-mj run`` case (fast-apply, feedback linearization, 10 kHz; the
scenario's duration unless ``--duration``) through :func:`bbw_mj.runs.execute.execute`
without plots, with the 3D channels at ``--rate`` and without them (``scene_rate=0``),
interleaved in one process, best of ``--repeat``; prints both wall and CPU times (this
process), their ratios, both log sizes, and the cost of one display sample and of the setup (model build,
geometry message) measured on their own.
"""

from __future__ import annotations

import argparse
import io
import tempfile
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

from bbw_mj.feel.profile import load_feel_profile
from bbw_mj.logs.scene3d import SceneChannels
from bbw_mj.params.scenarios import BUILTIN
from bbw_mj.params.testbed import load_testbed
from bbw_mj.rig.scene import RigScene
from bbw_mj.runs.execute import execute
from bbw_mj.runs.spec import RunSpec

#: Seconds of one run spent building and starting the 3D channels, writing their buffered
#: display samples (flush, mostly called from McapSink.samples) and in McapSink.samples.
SPENT = {"scene": 0.0, "flush": 0.0, "samples": 0.0}


def _timed(cls, name, key):
    """Wrap the method ``cls.name`` to add its wall time to SPENT[key]."""
    inner = getattr(cls, name)

    def wrapper(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return inner(*args, **kwargs)
        finally:
            SPENT[key] += time.perf_counter() - t0
    setattr(cls, name, wrapper)


class _TimedRigScene(RigScene):
    """RigScene whose build (the compiled model, geometry) counts as 3D code."""

    @classmethod
    def from_testbed(cls, testbed):
        t0 = time.perf_counter()
        try:
            return RigScene.from_testbed(testbed)
        finally:
            SPENT["scene"] += time.perf_counter() - t0


def _instrument():
    import bbw_mj.rig.scene
    from bbw_mj.logs.mcap import McapSink
    bbw_mj.rig.scene.RigScene = _TimedRigScene     # execute() imports it at each run
    _timed(SceneChannels, "start", "scene")
    _timed(SceneChannels, "flush", "flush")
    _timed(McapSink, "samples", "samples")


def timed_run(spec, folder, rate):
    """(wall s, CPU s of this process, log bytes, s building and starting the 3D channels,
    s in their flushes, s in McapSink.samples)."""
    SPENT.update(scene=0.0, flush=0.0, samples=0.0)
    t0, c0 = time.perf_counter(), time.process_time()
    out = execute(spec, folder, plots=False, scene_rate=rate, overwrite=True)
    return (time.perf_counter() - t0, time.process_time() - c0, out.log.stat().st_size,
            SPENT["scene"], SPENT["flush"], SPENT["samples"])


def parts(tb, n=2000):
    """(setup s: scene from the testbed + channels + geometry, s per display sample)."""
    t0 = time.perf_counter()
    scene = SceneChannels(RigScene.from_testbed(tb), 100.0)
    writer = Writer(io.BytesIO(), compression=CompressionType.ZSTD)
    writer.start()
    scene.start(writer, 1e-4)
    setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    for i in range(n):
        scene.frame(i * 0.01, 0.1 * (i % 10) / 10, 0.03, 4e6, 6e6, 100.0 + i % 7)
    return setup, (time.perf_counter() - t0) / n


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=None, help="s (default: the scenario's)")
    ap.add_argument("--rate", type=float, default=100.0, help="3D display rate, Hz")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    tb = load_testbed()
    setup, per_frame = parts(tb)
    _instrument()
    spec = RunSpec.for_setting(tb, load_feel_profile("conventional"), BUILTIN["fast-apply"],
                               duration=args.duration)
    duration = args.duration if args.duration is not None else spec.scenario.duration
    with tempfile.TemporaryDirectory() as tmp:
        timed_run(RunSpec.for_setting(tb, spec.feel, spec.scenario, duration=0.02),
                  Path(tmp) / "warm", args.rate)                  # imports, caches
        offs, ons = [], []
        for _ in range(args.repeat):            # interleaved; the least disturbed counts
            offs.append(timed_run(spec, Path(tmp) / "off", 0.0))
            ons.append(timed_run(spec, Path(tmp) / "on", args.rate))
    off, on = min(r[0] for r in offs), min(r[0] for r in ons)
    cpu_off, cpu_on = min(r[1] for r in offs), min(r[1] for r in ons)
    size_off, size_on = offs[0][2], ons[0][2]
    frames = int(duration * args.rate) + 1
    print(f"fast-apply, {duration:g} s simulated, 10 kHz control, execute() without plots, "
          f"best of {args.repeat}")
    print(f"  run without 3D channels   {off:8.3f} s wall  {cpu_off:8.3f} s CPU   "
          f"log {size_off / 1e6:7.3f} MB")
    print(f"  run with 3D at {args.rate:g} Hz    {on:8.3f} s wall  {cpu_on:8.3f} s CPU   "
          f"log {size_on / 1e6:7.3f} MB")
    print(f"  ratios with / without     {on / off:8.4f} wall {cpu_on / cpu_off:8.4f} CPU  "
          f"{size_on / size_off:8.4f} size  (+{(size_on - size_off) / 1e3:.1f} kB, "
          f"{(size_on - size_off) / frames:.0f} B per display sample)")
    # build + start + display samples + what McapSink.samples spends beyond its least time
    # without them (the extra bulk writes); a flush at the end counts twice (conservative)
    samples_off = min(o[5] for o in offs)
    shares = sorted((r[3] + r[4] + max(0.0, r[5] - r[4] - samples_off)) / r[0] for r in ons)
    print(f"  in the runs with 3D: scene build + start + display samples + extra time of "
          f"McapSink.samples = {shares[0] * 100:.2f} % of the run's wall time (best; median "
          f"{shares[len(shares) // 2] * 100:.2f} %, worst {shares[-1] * 100:.2f} %)  "
          "(target <= 5 %)")
    print(f"  measured alone: setup {setup * 1e3:.1f} ms, one display sample "
          f"{per_frame * 1e6:.1f} us; x {frames} samples + setup = "
          f"{(setup + frames * per_frame) * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
