"""The numerics study behind the default integrator and physics steps (docs/numerics.md).

Run ``python -m bbw_mj.studies.numerics`` to regenerate the tables: for each
candidate step, the largest change of the piston position and of the chamber
pressures when the step is halved, on three open-loop cases, and the cost per
step; the same for the closed loop (fast-apply, feedback linearization, with
the peak tracking error); then the open-loop rig table at 1, 10, 50 and 100 ms.
"""

from __future__ import annotations

import argparse
import time

import mujoco
import numpy as np

from bbw_mj.loop.open_loop import run_open_loop
from bbw_mj.params.testbed import load_testbed

#: The open-loop rig case of the hydraulics issue: constant pad force, a valve
#: step, then the valve closed.
RIG_CASE = dict(valve=lambda t: 0.2 if t < 0.02 else 0.0, pad_force=lambda t: 100.0)
BENCH_KW = {"load_mass": 5.0, "load_damping": 2.0e4, "s_k0": 0.01}


def cases(testbed):
    """(name, run(timestep, record_every) -> OpenLoopResult, duration s)."""
    tb_nf = testbed.replace(**{"friction.coulomb": 0.0})

    def kick(model, data, plant):
        data.qvel[plant.dof_adr] = 1e-3

    return [
        ("rig: valve step 0.2 for 20 ms, closed, 100 N pad", 0.1,
         lambda dt, k: run_open_loop(testbed, 0.1, RIG_CASE["valve"], RIG_CASE["pad_force"],
                                     timestep=dt, record_every=k)),
        ("bench: constant U = 0.15", 0.03,
         lambda dt, k: run_open_loop(testbed, 0.03, lambda t: 0.15, bench=True, timestep=dt,
                                     record_every=k, bench_kwargs=BENCH_KW)),
        ("bench: valve closed, oscillation", 0.05,
         lambda dt, k: run_open_loop(tb_nf, 0.05, lambda t: 0.0, bench=True, timestep=dt,
                                     record_every=k, init=kick,
                                     bench_kwargs={"load_mass": 5.0, "s_k0": 0.048})),
    ]


def halving_table(testbed, steps=(2e-5, 1e-5, 5e-6, 2.5e-6, 1.25e-6), sample=1e-4):
    """Open loop: (case, dt, max Δs_k m, max Δp Pa, cost µs/step) for dt against dt/2."""
    rows = []
    run_open_loop(testbed, 1e-3, lambda t: 0.1)   # compile the callbacks before timing
    for name, duration, run in cases(testbed):
        results = {}
        for dt in steps:
            k = int(round(sample / dt))
            t0 = time.perf_counter()
            results[dt] = run(dt, k)
            results[dt].cost_us = (time.perf_counter() - t0) / (duration / dt) * 1e6
        for a, b in zip(steps, steps[1:]):
            ra, rb = results[a], results[b]
            ds = np.abs(ra.s_k - rb.s_k).max()
            dp = max(np.abs(ra.p1 - rb.p1).max(), np.abs(ra.p2 - rb.p2).max())
            rows.append((name, a, ds, dp, ra.cost_us))
    return rows


def closed_loop_table(testbed, steps=(2e-5, 1e-5, 5e-6, 2.5e-6, 1.25e-6),
                      duration=0.3):
    """Closed loop (fast-apply, feedback linearization, 10 kHz, ideal sensors).

    Rows (dt, peak |tracking error| m, relative change of that peak on halving,
    max Δs_k m, max Δp Pa, CPU s of this process per simulated s); the last step has no
    change.  CPU time rather than wall time: on a shared machine it moves far less with
    the other jobs (the loop is single-threaded).
    """
    from bbw_mj.feel.profile import load_feel_profile
    from bbw_mj.loop.simulate import simulate
    from bbw_mj.params.scenarios import BUILTIN
    from bbw_mj.controllers.feedback_linearization import FeedbackLinearizingController
    runs = {}
    for dt in steps:
        t0 = time.process_time()
        r = simulate(testbed, load_feel_profile("conventional"), BUILTIN["fast-apply"],
                     FeedbackLinearizingController(testbed, 1e-4), duration=duration,
                     physics_step=dt)
        runs[dt] = (r, (time.process_time() - t0) / duration)
    rows = []
    for a, b in zip(steps, (*steps[1:], None)):
        ra, cpu = runs[a]
        peak = float(np.abs(ra["tracking_error"]).max())
        if b is None:
            rows.append((a, peak, None, None, None, cpu))
            continue
        rb = runs[b][0]
        peak_b = float(np.abs(rb["tracking_error"]).max())
        ds = float(np.abs(ra["piston_position"] - rb["piston_position"]).max())
        dp = float(max(np.abs(ra["p1"] - rb["p1"]).max(), np.abs(ra["p2"] - rb["p2"]).max()))
        rows.append((a, peak, abs(peak - peak_b) / peak_b, ds, dp, cpu))
    return rows


def open_loop_table(testbed, dt, at=(1e-3, 1e-2, 5e-2, 1e-1)):
    a = run_open_loop(testbed, 0.1, RIG_CASE["valve"], RIG_CASE["pad_force"], timestep=dt)
    b = run_open_loop(testbed, 0.1, RIG_CASE["valve"], RIG_CASE["pad_force"], timestep=dt / 2)
    rows = []
    for t in at:
        x, y = a.at(t), b.at(t)
        rows.append((t, x, {k: x[k] - y[k] for k in x}))
    return rows


def integrator_cost(testbed, dt):
    """µs per step of the rig with the hydraulics, per integrator."""
    from bbw_mj.rig.accessor import Rig
    from bbw_mj.rig.spec import build_spec
    out = {}
    for name in ("mjINT_EULER", "mjINT_IMPLICITFAST", "mjINT_IMPLICIT"):
        spec = build_spec(testbed, timestep=dt)
        spec.option.integrator = getattr(mujoco.mjtIntegrator, name)
        model = spec.compile()
        data = mujoco.MjData(model)
        rig = Rig(model, data, testbed)
        rig.reset_to_rest()
        data.ctrl[rig.plant.actuator_id] = 0.1
        n = 20000
        t0 = time.perf_counter()
        for _ in range(n):
            rig.step_period(1)
        out[name] = (time.perf_counter() - t0) / n * 1e6
    return out


def main(argv=None) -> None:
    argparse.ArgumentParser(
        prog="python -m bbw_mj.studies.numerics",
        description="The step-halving study behind the default physics steps "
                    "(docs/numerics.md): prints its tables in Markdown. No options.").parse_args(argv)
    from bbw_mj.runs.provenance import made_with
    tb = load_testbed()
    print(made_with() + "\n")
    print("## Step halving (max over the run; samples every 0.1 ms)\n")
    print("| case | step dt | max Δs_k (dt vs dt/2) | max Δp (dt vs dt/2) | cost at dt |")
    print("|---|---|---|---|---|")
    for name, dt, ds, dp, cost in halving_table(tb):
        print(f"| {name} | {dt * 1e6:g} µs | {ds * 1e6:.3f} µm | {dp / 1e5:.4f} bar | {cost:.1f} µs/step |")
    print("\n## Closed loop: fast-apply, first 0.3 s, feedback linearization, 10 kHz\n")
    print("| step dt | peak tracking error | change on halving | max Δs_k (dt vs dt/2) "
          "| max Δp (dt vs dt/2) | CPU per simulated s |")
    print("|---|---|---|---|---|---|")
    for dt, peak, rel, ds, dp, cpu in closed_loop_table(tb):
        change = ("" if rel is None else f"{rel * 100:.1f} % | {ds * 1e6:.3f} µm | "
                  f"{dp / 1e5:.4f} bar")
        print(f"| {dt * 1e6:g} µs | {peak * 1e6:.2f} µm | {change or ' |  | '} | {cpu:.2f} s |")
    dt = 2.5e-6
    print(f"\n## Open-loop rig run at dt = {dt * 1e6:g} µs (difference to dt/2 beside each value)\n")
    print("| t | s_k | ṡ_k | p1 | p2 |")
    print("|---|---|---|---|---|")
    for t, x, d in open_loop_table(tb, dt):
        print(f"| {t * 1e3:g} ms | {x['s_k'] * 1e3:.4f} mm ({d['s_k'] * 1e6:+.3f} µm) "
              f"| {x['v_k'] * 1e3:.3f} mm/s ({d['v_k'] * 1e3:+.4f} mm/s) "
              f"| {x['p1'] / 1e5:.3f} bar ({d['p1'] / 1e5:+.4f}) "
              f"| {x['p2'] / 1e5:.3f} bar ({d['p2'] / 1e5:+.4f}) |")
    print(f"\n## Cost per step by integrator (rig + hydraulics, dt = {dt * 1e6:g} µs)\n")
    for name, us in integrator_cost(tb, dt).items():
        print(f"- {name}: {us:.1f} µs/step")


if __name__ == "__main__":
    main()
