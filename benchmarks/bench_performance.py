"""Performance harness: µs per physics step of each layer, against a scipy solve_ivp loop.

Run: ``python benchmarks/bench_performance.py [--duration 0.3] [--repeat 3] [--memory] [--long]``.
Prints, side by side in one process, on the reference fast-apply run at the
default settings (the model's physics step, 10 µs, and 10 kHz control):

(a) the bare compiled model stepped by MuJoCo (``mj_step``), no hydraulics
(b) with the hydraulics only, between ``mj_step1`` and ``mj_step2`` (valve held)
(c) the full closed loop (sensors, reference, controller), no log
(d) the full loop with MCAP logging

the ratios (b)/(a), (c)/(a), (d)/(a), the real-time factor of (d); the same
scenario with ``benchmarks/scipy_baseline.py`` (solve_ivp) at matched
accuracy and the speed ratio; with ``--memory`` the peak RSS of a 10 s and a
100 s simulated run (coarse 25 µs step and 1 kHz control, to finish in
minutes) in subprocesses; with ``--long`` a 10-minute simulated run (25 µs
step, 1 kHz control, streamed to MCAP) with per-minute loop-gap, pressure and
error maxima to show memory and drift.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bbw_mj.feel.profile import load_feel_profile  # noqa: E402
from bbw_mj.logs.mcap import McapSink  # noqa: E402
from bbw_mj.loop.channels import CHANNELS  # noqa: E402
from bbw_mj.loop.simulate import simulate  # noqa: E402
from bbw_mj.params.scenarios import BUILTIN  # noqa: E402
from bbw_mj.params.testbed import load_testbed  # noqa: E402
from bbw_mj.rig.accessor import Rig  # noqa: E402
from bbw_mj.rig.spec import build_model  # noqa: E402
from bbw_mj.rig.stepping import steps_with_sensors  # noqa: E402
from bbw_mj.controllers.feedback_linearization import FeedbackLinearizingController  # noqa: E402


def per_step_bare(tb, n):
    model = build_model(tb)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    t0 = time.perf_counter()
    mujoco.mj_step(model, data, nstep=n)
    return (time.perf_counter() - t0) / n * 1e6


def per_step_hydraulics(tb, n):
    model = build_model(tb)
    data = mujoco.MjData(model)
    rig = Rig(model, data, tb)
    mujoco.mj_resetDataKeyframe(model, data, 0)
    physics = rig.physics()
    data.ctrl[0] = 0.05
    steps_with_sensors(physics, 1)
    t0 = time.perf_counter()
    for _ in range(n // 80):
        steps_with_sensors(physics, 80)
    return (time.perf_counter() - t0) / (n // 80 * 80) * 1e6


def per_step_loop(tb, duration, log: bool, compiled: bool = True, physics_step=None):
    prof = load_feel_profile("conventional")
    with tempfile.TemporaryDirectory() as tmp:
        sinks = [McapSink(Path(tmp) / "b.mcap", units=CHANNELS, attachments={}, metadata={})] if log else []
        t0 = time.perf_counter()
        r = simulate(tb, prof, BUILTIN["fast-apply"], FeedbackLinearizingController(tb, 1e-4),
                     duration=duration, sinks=sinks, record=not log, compiled=compiled,
                     physics_step=physics_step)
        wall = time.perf_counter() - t0
    steps = duration / r.timing.physics_step
    return wall / steps * 1e6, wall, r


def memory_run(duration):
    code = ("import resource, sys\nfrom bbw_mj.cli import main\n"
            f"main(['run', '--duration', '{duration}', '--no-plots', '--quiet', '--physics-step', "
            "'2.5e-05', '--control-rate', '1000', '--scenario', 'sine', '--out', sys.argv[1]])\n"
            "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", code, tmp], capture_output=True, text=True,
                             check=True).stdout
        return int(out.strip().splitlines()[-1]) / 1024.0, time.perf_counter() - t0


class WindowStats:
    """Per-window maxima of the loop gap and pressure bounds (a loop sink)."""

    def __init__(self, window_s):
        self.window = window_s
        self.rows = []

    def start(self, info):
        pass

    def sample(self, index, v, terms):
        w = int(v["time"] // self.window)
        if w == len(self.rows):
            self.rows.append([0.0, float("inf"), 0.0, float("inf"), 0.0, 0.0])
        r = self.rows[w]
        r[0] = max(r[0], v["loop_gap"])
        r[1] = min(r[1], v["p1"], v["p2"])
        r[2] = max(r[2], v["p1"], v["p2"])
        r[4] = max(r[4], abs(v["tracking_error"]))

    def finish(self, status, message=""):
        pass


def long_run(minutes=10.0):
    """10 min simulated (sine force) at a coarse 25 µs step and 1 kHz control, streaming
    to an MCAP log: peak RSS growth and drift of loop gap, pressure bounds and error."""
    import resource

    from bbw_mj.logs.mcap import McapSink
    tb = load_testbed()
    stats = WindowStats(60.0)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    with tempfile.TemporaryDirectory() as tmp:
        sink = McapSink(Path(tmp) / "long.mcap", units=CHANNELS, attachments={}, metadata={})
        t0 = time.perf_counter()
        simulate(tb, load_feel_profile("conventional"), BUILTIN["sine"],
                 FeedbackLinearizingController(tb, 1e-3), control_period=1e-3,
                 physics_step=2.5e-5, duration=minutes * 60, sinks=[sink, stats], record=False)
        wall = time.perf_counter() - t0
        size = (Path(tmp) / "long.mcap").stat().st_size
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(f"  long run: {minutes:g} min simulated in {wall:.0f} s wall, log {size / 1e6:.0f} MB, "
          f"peak RSS {rss0:.0f} → {rss1:.0f} MiB")
    print("    minute  max loop gap   p min     p max     peak |error|")
    for i, (gap, pmin, pmax, _, err, _) in enumerate(stats.rows):
        print(f"    {i:>6}  {gap * 1e6:9.4f} µm  {pmin / 1e5:6.2f} bar  {pmax / 1e5:6.2f} bar  "
              f"{err * 1e3:8.4f} mm")


def scipy_comparison(tb, duration):
    """MuJoCo loop against the solve_ivp loop at matched accuracy.

    Identical physics for both: no dry friction (MuJoCo's sticks, solve_ivp's
    cannot).  Accuracy of each: the largest piston-position difference to the
    solve_ivp loop at rtol 1e-10 over the run.  "Matched" is the loosest
    solve_ivp tolerance whose error is at most MuJoCo's.
    """
    from scipy_baseline import run_scipy
    tb0 = tb.replace(**{"friction.coulomb": 0.0})
    _, wall_m, r0 = per_step_loop(tb0, duration, log=False)
    ref = run_scipy(duration, rtol=1e-10, atol_scale=1e-12, testbed=tb0)
    mj_err = np.abs(r0["piston_position"] - ref[1]).max()
    print(f"  MuJoCo loop (no dry friction): {wall_m:6.2f} s wall, error {mj_err * 1e6:6.2f} µm"
          f" (against solve_ivp at rtol 1e-10)")
    matched = None
    for rtol in (1e-4, 1e-5, 1e-6, 1e-7, 1e-8):
        ts, ss, es, wall_s = run_scipy(duration, rtol=rtol, testbed=tb0)
        err = np.abs(ss - ref[1]).max()
        if err <= mj_err and matched is None:
            matched = (rtol, wall_s)
        print(f"  solve_ivp loop, rtol {rtol:g}: {wall_s:6.2f} s wall, error {err * 1e6:8.3f} µm"
              f" → MuJoCo {wall_s / wall_m:5.2f}x faster")
    if matched:
        print(f"  at matched accuracy (rtol {matched[0]:g}): MuJoCo {matched[1] / wall_m:5.2f}x "
              f"faster than solve_ivp (target >= 15)")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=0.3, help="simulated s of fast-apply")
    ap.add_argument("--memory", action="store_true", help="also the 10 s / 100 s memory runs")
    ap.add_argument("--repeat", type=int, default=3, help="rounds; the best of each layer counts")
    ap.add_argument("--no-scipy", action="store_true")
    ap.add_argument("--long", action="store_true", help="also the 10 min simulated run")
    ap.add_argument("--coarse", action="store_true",
                    help="also the real-time factor of (d) at twice the default physics step")
    args = ap.parse_args()
    tb = load_testbed()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
          f"mujoco {mujoco.__version__}")
    n = 40000
    # Best of --repeat interleaved rounds: the least disturbed run of each layer
    # (as timeit), so that a neighbour's burst on a shared machine does not land
    # in one layer only.
    rounds = []
    for _ in range(args.repeat):
        rounds.append((per_step_bare(tb, n), per_step_hydraulics(tb, n),
                       per_step_loop(tb, args.duration, log=False),
                       per_step_loop(tb, args.duration, log=True),
                       per_step_loop(tb, args.duration, log=False, compiled=False)))
    a = min(r[0] for r in rounds)
    b = min(r[1] for r in rounds)
    c, wall_c, rc = min((r[2] for r in rounds), key=lambda x: x[0])
    d, wall_d, _ = min((r[3] for r in rounds), key=lambda x: x[0])
    cp, _, rp = min((r[4] for r in rounds), key=lambda x: x[0])
    assert rc.info["compiled"] and not rp.info["compiled"]
    print(f"best of {args.repeat} interleaved rounds")
    print(f"fast-apply, first {args.duration:g} s, physics step {rc.timing.physics_step * 1e6:g} µs, "
          f"control {1 / rc.timing.control_period:g} Hz")
    print(f"  (a) bare MuJoCo step            {a:8.2f} µs/step")
    print(f"  (b) + hydraulic step           {b:8.2f} µs/step   (b)/(a) = {b / a:5.2f}")
    print(f"  (c) full closed loop, compiled  {c:8.2f} µs/step   (c)/(a) = {c / a:5.2f}  (target <= 1.3)")
    print(f"  (d) closed loop + MCAP log      {d:8.2f} µs/step   (d)/(a) = {d / a:5.2f}  (target <= 1.5)")
    print(f"  (c') the same loop in Python    {cp:8.2f} µs/step   (c')/(a) = {cp / a:5.2f}  "
          f"(compiled {cp / c:4.2f}x faster)")
    rtf = args.duration / wall_d
    print(f"  real-time factor of (d)         {rtf:8.3f}  (sim s per wall s; target >= 2.5)")
    # Where the time goes, per control period: differences of the layers (the compiled
    # loop runs a chunk in one call, so it cannot time its parts from inside).
    n_sub = rc.timing.substeps
    total = d * n_sub
    parts = [("MuJoCo's step, bare (mechanics, loop closure, friction)", a * n_sub),
             ("hydraulic step", (b - a) * n_sub),
             ("compiled chain: sensors, reference, controller, metrics, records", (c - b) * n_sub),
             ("MCAP logging (/sample and /controller, CDR, in Python)", (d - c) * n_sub)]
    print(f"  where the time goes, per {rc.timing.control_period * 1e6:g} µs control period "
          f"({n_sub} physics steps) of (d):")
    for label, us in parts:
        print(f"    {label:<66} {us:7.1f} µs  {us / total * 100:5.1f} %")
    print(f"    real time needs <= {rc.timing.control_period * 1e6:g} µs, 2.5× real time "
          f"<= {rc.timing.control_period * 1e6 / 2.5:g} µs")
    if args.coarse:
        step = 2 * rc.timing.physics_step
        best = min(per_step_loop(tb, args.duration, log=True, physics_step=step)[1]
                   for _ in range(args.repeat))
        print(f"  real-time factor of (d) at a {step * 1e6:g} µs step: "
              f"{args.duration / best:8.3f}")
    if not args.no_scipy:
        scipy_comparison(tb, args.duration)
    if args.long:
        long_run()
    if args.memory:
        for dur in (10, 100):
            rss, wall = memory_run(dur)
            print(f"  peak RSS of a {dur:>3} s simulated run (25 µs step, 1 kHz, no plots): "
                  f"{rss:7.1f} MiB ({wall:.0f} s wall)")


if __name__ == "__main__":
    main()
