"""Wall time of a 3-field plant fit on a 2 s record (``bbw-mj identify``'s work).

Run: ``python benchmarks/bench_identify.py [--threads 2] [--physics-step 1e-5] [--json FILE]``.

The record: the default ``bbw-mj excite`` chirp (3 → 60 Hz, ±0.05, 150 N preload) made
1.7 s long (2.0 s with preload, positioning and tail), simulated on the reference
testbed with valve gain +20 %, bulk modulus −20 % and Coulomb friction +20 % and measured
by the realistic sensors (seed 1); the fit of those three fields starts from the
reference testbed, on ``--threads`` threads of this process (one replay per thread at a
time; the compiled loop runs without the GIL), two force passes, the default physics
step.  The compiled loop is loaded before the clock starts.  Prints one JSON document:
wall time, replays, replays per second, the fitted values' errors and their intervals.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from bbw_mj.params.presets import realistic
from bbw_mj.params.testbed import load_testbed
from bbw_mj.studies.excite import Excitation
from bbw_mj.studies.executors import make_executor
from bbw_mj.studies.identify.fit import DEFAULT_SIGMA, Problem, fit
from bbw_mj.studies.identify.records import read_record, write_record_csv
from bbw_mj.studies.identify.replay import REPLAY_STEP, synthesize

FIELDS = ("valve.rated_flow", "fluid.bulk_modulus", "friction.coulomb")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--physics-step", type=float, default=REPLAY_STEP)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    start = load_testbed("reference")
    truth = start.replace(**{"valve.rated_flow": start.valve.rated_flow * 1.2,
                             "fluid.bulk_modulus": start.fluid.bulk_modulus * 0.8,
                             "friction.coulomb": start.friction.coulomb * 1.2})
    exc = Excitation("chirp", duration_s=1.7)
    ft, ff = exc.force()
    cols = synthesize(truth, exc.valve(), exc.dt, ft, ff, physics_step=args.physics_step,
                      sensors=realistic(truth, seed=1).sensors)
    with tempfile.TemporaryDirectory() as tmp:
        rec = read_record(write_record_csv(cols, Path(tmp) / "bench.csv"))
    problem = Problem(start, FIELDS, (rec,), {rec.name: ("pedal_angle", "p1", "p2")},
                      dict(DEFAULT_SIGMA), args.physics_step)
    with make_executor(threads=args.threads) as ex:
        t0 = time.perf_counter()
        res = fit(problem, ex)
        wall = time.perf_counter() - t0
    out = {"record_s": rec.duration, "samples": int(rec.time.size), "fields": list(FIELDS),
           "physics_step_s": args.physics_step, "threads": args.threads,
           "wall_s": round(wall, 2), "replays": res.cases,
           "replays_per_s": round(res.cases / wall, 2),
           "relative_error": {f: float(v / getattr(getattr(truth, f.split(".")[0]),
                                                   f.split(".")[1]) - 1)
                              for f, v in zip(FIELDS, res.value)},
           "ci95_relative": {f: float(c / v) for f, c, v in zip(FIELDS, res.ci, res.value)},
           "status": dict(zip(FIELDS, res.status))}
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return out


if __name__ == "__main__":
    main()
