"""Where MuJoCo's own step of the rig goes, and which model options make it cheaper.

Run: ``python benchmarks/profile_step.py [--steps 20000] [--repeat 5]``.

1. **Timers**: MuJoCo's per-stage timers (``mjData.timer``) over a stretch of the
   reference run's physics (valve open, pad pushed, hydraulics compiled), with a
   ``time.perf_counter`` timer callback (its own cost inflates every stage alike:
   read the shares, not the absolute numbers).
2. **Ablation**: µs per step of the bare step (mj_step1, the compiled hydraulics,
   mj_step2; no controller) with one part of the model disabled at a time (frictionloss,
   equality, joint limits, sensors): the cost of each part, best of ``--repeat``.
3. **Options**: µs per step and the change of a closed-loop run (fast-apply, first
   0.3 s, feedback linearization at 10 kHz) for solver options that keep the
   physics, against the convergence criterion of docs/numerics.md (piston < 1 µm,
   pressures < 0.1 bar, peak tracking error < 5 %).
"""

from __future__ import annotations

import argparse
import platform
import time

import mujoco
import numpy as np

from bbw_mj.feel.profile import load_feel_profile
from bbw_mj.loop.simulate import simulate
from bbw_mj.params.scenarios import load_scenario
from bbw_mj.params.testbed import load_testbed
from bbw_mj.rig.accessor import Rig
from bbw_mj.rig.spec import build_spec
from bbw_mj.rig.stepping import steps_with_sensors as _steps
from bbw_mj.controllers.registry import make_controller

#: Options that do not change the model's physics, only how MuJoCo solves it.
OPTIONS = {
    "default": {},
    "jacobian=dense": {"jacobian": mujoco.mjtJacobian.mjJAC_DENSE},
    "jacobian=sparse": {"jacobian": mujoco.mjtJacobian.mjJAC_SPARSE},
    "solver=CG": {"solver": mujoco.mjtSolver.mjSOL_CG},
    "solver=PGS": {"solver": mujoco.mjtSolver.mjSOL_PGS},
    "iterations=10": {"iterations": 10},
    "iterations=3": {"iterations": 3},
    "ls_iterations=10": {"ls_iterations": 10},
    "tolerance=1e-6": {"tolerance": 1e-6},
    "no warmstart": {"disableflags": mujoco.mjtDisableBit.mjDSBL_WARMSTART},
}
ABLATIONS = {
    "full model": 0,
    "no frictionloss": mujoco.mjtDisableBit.mjDSBL_FRICTIONLOSS,
    "no equality (loop open)": mujoco.mjtDisableBit.mjDSBL_EQUALITY,
    "no joint limits": mujoco.mjtDisableBit.mjDSBL_LIMIT,
    "no sensors": mujoco.mjtDisableBit.mjDSBL_SENSOR,
    "no constraints at all": mujoco.mjtDisableBit.mjDSBL_CONSTRAINT,
}


def _model(testbed, options: dict | None = None, disable: int = 0):
    spec = build_spec(testbed)
    model = spec.compile()
    for name, value in (options or {}).items():
        if name == "disableflags":
            model.opt.disableflags |= int(value)
        else:
            setattr(model.opt, name, value)
    model.opt.disableflags |= int(disable)
    return model


def _warm(model, testbed):
    data = mujoco.MjData(model)
    rig = Rig(model, data, testbed)
    rig.reset_to_rest()
    data.ctrl[rig.plant.actuator_id] = -0.2
    pad = model.body("pad").id
    data.xfrc_applied[pad, 0] = 200.0
    return data, rig.physics()


def bare_step_us(testbed, steps: int, variants: dict, repeat: int, *, disable: bool) -> dict:
    """Best µs per physics step of each variant (compiled hydraulics, compiled caller: no
    Python per step), measured in interleaved rounds so that a load change hits every variant."""
    models = {k: _model(testbed, None if disable else v, v if disable else 0)
              for k, v in variants.items()}
    best = dict.fromkeys(variants, np.inf)
    for _ in range(repeat):
        for label, model in models.items():
            data, physics = _warm(model, testbed)
            _steps(physics, 1)
            t0 = time.perf_counter()
            _steps(physics, steps)
            best[label] = min(best[label], (time.perf_counter() - t0) / steps * 1e6)
    return best


def timer_shares(testbed, steps: int) -> dict[str, float]:
    """Share of each MuJoCo timer stage in the step (with a Python timer callback; the
    timers count from the warm-up's reset)."""
    model = _model(testbed)
    data, physics = _warm(model, testbed)
    _steps(physics, 1)
    mujoco.set_mjcb_time(time.perf_counter)
    try:
        _steps(physics, steps)
    finally:
        mujoco.set_mjcb_time(None)
    total = data.timer[mujoco.mjtTimer.mjTIMER_STEP].duration
    out = {}
    # Top-level stages of mj_step (the pos_* and col_* timers are parts of 'position').
    for name in ("POSITION", "VELOCITY", "ACTUATION", "CONSTRAINT", "ADVANCE"):
        d = data.timer[int(getattr(mujoco.mjtTimer, "mjTIMER_" + name))].duration
        out[name.lower()] = d / total
    out["other (sensors, energy, checks)"] = 1.0 - sum(out.values())
    return out


def closed_loop(testbed, options=None):
    """(tracking error, piston position, p1, wall s) of fast-apply, first 0.3 s."""
    import bbw_mj.loop.simulate as loop_simulate
    feel, scenario = load_feel_profile("conventional"), load_scenario("fast-apply")
    original = loop_simulate.build_spec

    def with_options(tb, **kw):           # the loop's model with the solver options set
        spec = original(tb, **kw)
        for name, value in (options or {}).items():
            if name == "disableflags":
                spec.option.disableflags |= int(value)
            else:
                setattr(spec.option, name, value)
        return spec
    loop_simulate.build_spec = with_options
    try:
        t0 = time.perf_counter()
        r = simulate(testbed, feel, scenario, make_controller("feedback-linearization", testbed,
                                                               1e-4), duration=0.3)
        wall = time.perf_counter() - t0
    finally:
        loop_simulate.build_spec = original
    return r["tracking_error"], r["piston_position"], r["p1"], wall


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=20000, help="physics steps per measurement")
    ap.add_argument("--repeat", type=int, default=5, help="best of N")
    args = ap.parse_args(argv)
    tb = load_testbed("reference")
    print(f"# {platform.machine()}, {platform.python_version()}, MuJoCo {mujoco.__version__}, "
          f"step {_model(tb).opt.timestep:g} s, best of {args.repeat} x {args.steps} steps")
    print("\n## MuJoCo's timers (share of mj_step, Python timer callback)\n")
    for name, share in sorted(timer_shares(tb, args.steps).items(), key=lambda kv: -kv[1]):
        print(f"| {name} | {share * 100:.1f} % |")
    print("\n## Ablation: µs per bare step with one part disabled\n")
    cost = bare_step_us(tb, args.steps, ABLATIONS, args.repeat, disable=True)
    for label, us in cost.items():
        print(f"| {label} | {us:.3f} µs | {us / cost['full model']:.3f} |")
    print("\n## Solver options: cost and the change of the closed loop\n")
    print("| option | µs per bare step | ratio | max Δ piston | max Δ p1 | peak error change |")
    print("|---|---|---|---|---|---|")
    e0, s0, p0, _ = closed_loop(tb)
    cost = bare_step_us(tb, args.steps, OPTIONS, args.repeat, disable=False)
    for label, opts in OPTIONS.items():
        us, base = cost[label], cost["default"]
        e, s, p, _ = closed_loop(tb, opts)
        peak0, peak = np.max(np.abs(e0)), np.max(np.abs(e))
        print(f"| {label} | {us:.3f} | {us / base:.3f} | {np.max(np.abs(s - s0)) * 1e6:.4f} µm | "
              f"{np.max(np.abs(p - p0)) / 1e5:.5f} bar | {(peak - peak0) / peak0 * 100:+.3f} % |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
