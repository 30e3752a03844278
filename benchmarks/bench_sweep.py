"""Sweep throughput: cases per minute on 1 and 2 local workers, and the Dask overhead.

Run: ``python benchmarks/bench_sweep.py [--cases 8] [--duration 0.2] [--repeat 2]``.

* closed loop: ``--cases`` cases of fast-apply (``--duration`` s each, the model's
  default physics step) on a local pool of 1 and of 2 worker processes, and on 2
  threads of this process (``make_executor(threads=2)``); the pools
  are started and warmed (imports, the compiled callbacks and the compiled loop loaded) before the clock starts, so the figure is
  the steady rate a long sweep sees.  The speed-up should approach 2 on 2 idle
  cores.
* per-case overhead of the Dask path: the same quasi-static cases (about 4 ms
  each, so the executor dominates) on a local pool of 2 and on a Dask
  LocalCluster of 2 workers on 127.0.0.1; (t_dask − t_local)/n.  The same
  difference is also taken on the closed-loop cases.

* the machine's own ceiling: a fixed pure-Python loop on 2 processes against 1
  (2.0 on two free cores), and the worker slots' utilization (in-worker time of
  the cases over workers × wall time): a speed-up below 2 with a utilization
  near 1 comes from the cores, not from the executor.

Each timing is the best of ``--repeat`` runs (the machine may be shared).
Prints one JSON document (``--json FILE`` also writes it).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from bbw_mj.studies.executors import make_executor
from bbw_mj.studies.sweep.definition import sweep_from_table
from bbw_mj.studies.sweep.runner import run_sweep


def _warm(seconds: float = 0.0) -> int:
    """Import what a case needs and load the compiled loop and physics (a 2 ms run; about
    0.7 s once per process), then hold the worker (so each worker gets one)."""
    import os

    import bbw_mj.loop.channels  # noqa: F401
    import bbw_mj.controllers.feedback_linearization  # noqa: F401
    from bbw_mj import RunSpec, load_feel_profile, load_scenario, load_testbed
    RunSpec.for_setting(load_testbed("reference"), load_feel_profile("conventional"),
                        load_scenario("fast-apply"), duration=0.002).simulate(record=False)
    time.sleep(seconds)                     # (the compiled loop loaded from numba's cache)
    return os.getpid()


def warm_up(ex, workers: int) -> None:
    client = getattr(ex, "client", None)
    if client is not None:
        client.run(_warm)
    elif "thread" in ex.description:     # one process: warm it once
        ex.submit(_warm, 0.0).result()
    else:
        pids = {f.result() for f in [ex.submit(_warm, 1.0) for _ in range(workers)]}
        assert len(pids) == workers, pids


def definition(cases: int, duration: float, model: str, physics_step=None):
    """``cases`` r1 values on fast-apply (distinct cases, all valid)."""
    values = [0.062 + 0.016 * i / max(cases - 1, 1) for i in range(cases)]
    table = {"name": f"bench-{model}", "model": model, "duration": duration,
             "fields": [{"path": "geometry.r1", "values": values}]}
    if physics_step is not None:
        table["physics_step"] = physics_step
    return sweep_from_table(table)


def timed(d, make, workers: int, repeat: int) -> tuple[float, float, float]:
    """(best wall time of the sweep, executor start-up, mean in-worker time per case), s."""
    best, startup, in_worker = float("inf"), 0.0, 0.0
    for _ in range(repeat):
        t0 = time.perf_counter()
        with make() as ex:
            warm_up(ex, workers)
            startup = time.perf_counter() - t0
            with tempfile.TemporaryDirectory() as tmp:
                t1 = time.perf_counter()
                r = run_sweep(d, Path(tmp), ex, plots=False)
                wall = time.perf_counter() - t1
                if wall < best:
                    best = wall
                    recs = [json.loads(p.read_text()) for p in Path(tmp, "cases").glob("*.json")]
                    in_worker = sum(x["wall_s"] for x in recs) / len(recs)
        assert r.counts["ok"] == len(r.rows), r.counts
    return best, startup, in_worker


def _spin(n: int) -> float:
    """A fixed pure-Python loop: the machine's own parallel ceiling, s."""
    t0 = time.perf_counter()
    s = 0
    for i in range(n):
        s += i
    return time.perf_counter() - t0


def machine_ceiling(repeat: int, n: int = 20_000_000) -> float:
    """Throughput of 2 processes spinning against 1 (2.0 on two free cores)."""
    import multiprocessing
    one, two = float("inf"), float("inf")
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        pool.map(abs, [1, 2])
        for _ in range(repeat):
            t0 = time.perf_counter()
            pool.map(_spin, [n])
            one = min(one, time.perf_counter() - t0)
            t0 = time.perf_counter()
            pool.map(_spin, [n, n], chunksize=1)
            two = min(two, time.perf_counter() - t0)
    return 2 * one / two


def default_physics_step() -> float:
    """The reference model's physics step, s (what the cases use)."""
    from bbw_mj.params.testbed import load_testbed
    from bbw_mj.rig.spec import build_model
    return float(build_model(load_testbed()).opt.timestep)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--cases", type=int, default=8, help="closed-loop cases per sweep")
    ap.add_argument("--duration", type=float, default=0.2, help="simulated s per case")
    ap.add_argument("--cheap-cases", type=int, default=200, help="quasi-static cases")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--no-dask", action="store_true")
    ap.add_argument("--json", default=None, metavar="FILE")
    args = ap.parse_args()

    closed = definition(args.cases, args.duration, "closed-loop")
    cheap = definition(args.cheap_cases, 0.3, "quasi-static")
    res: dict = {"cases": args.cases, "duration_s": args.duration,
                 "physics_step_s": default_physics_step(), "cheap_cases": args.cheap_cases}
    res["machine_ceiling_2_vs_1"] = machine_ceiling(args.repeat)
    t1, _, w1 = timed(closed, lambda: make_executor(1), 1, args.repeat)
    t2, _, w2 = timed(closed, lambda: make_executor(2), 2, args.repeat)
    res["closed_loop"] = {"wall_1_worker_s": t1, "wall_2_workers_s": t2,
                          "cases_per_min_1": 60 * args.cases / t1,
                          "cases_per_min_2": 60 * args.cases / t2, "speedup": t1 / t2,
                          "in_worker_per_case_1_s": w1, "in_worker_per_case_2_s": w2,
                          # busy fraction of the worker slots: 1 = no executor idle time
                          "slot_utilization_1": args.cases * w1 / t1,
                          "slot_utilization_2": args.cases * w2 / (2 * t2)}
    tt, _, wt = timed(closed, lambda: make_executor(threads=2), 2, args.repeat)
    res["closed_loop"].update({"wall_2_threads_s": tt, "cases_per_min_2_threads": 60 * args.cases / tt,
                               "in_worker_per_case_2_threads_s": wt})
    c2, _, _ = timed(cheap, lambda: make_executor(2), 2, args.repeat)
    res["quasi_static_local_2"] = {"wall_s": c2, "per_case_ms": 1e3 * c2 / args.cheap_cases}
    if not args.no_dask:
        try:
            import distributed  # noqa: F401
        except ImportError:
            res["dask"] = "not installed (pip install 'bbw-mj[dask]')"
        else:
            cd, start, _ = timed(cheap, lambda: make_executor(dask_local=2), 2, args.repeat)
            td, _, _ = timed(closed, lambda: make_executor(dask_local=2), 2, args.repeat)
            res["dask"] = {
                "cluster_start_s": start,
                "quasi_static_wall_s": cd,
                "overhead_per_case_ms": 1e3 * (cd - c2) / args.cheap_cases,
                "closed_loop_wall_2_workers_s": td,
                "closed_loop_overhead_per_case_ms": 1e3 * (td - t2) / args.cases,
            }
    text = json.dumps(res, indent=1)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")


if __name__ == "__main__":
    main()

