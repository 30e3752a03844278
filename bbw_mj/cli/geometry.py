"""The ``compare``, ``sweep`` and ``optimize`` subcommands of ``bbw-mj`` (docs/geometry.md).

``register(subparsers)`` adds them to the parser of :mod:`bbw_mj.cli.main`; errors are
:class:`~bbw_mj.errors.BbwError` subclasses, which it prints as one
line (exit 2).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import sys
from pathlib import Path

from bbw_mj.cli.common import (add_controller_args, add_out_args, announce_compile, print_rows,
                               show_progress)


def _preflight(args, kind: str, out) -> None:
    """Refuse a busy or occupied --out before the work starts (bbw_mj.runs.outdir)."""
    from bbw_mj.runs.outdir import preflight
    preflight(out, kind, overwrite=args.overwrite)


@contextlib.contextmanager
def _claim(args, kind: str, out):
    """The output folder of this command, claimed (bbw_mj.runs.outdir: lock, marker); an
    OS error while writing it is one line naming the file (or the folder)."""
    from bbw_mj.runs.outdir import OutputIOError, claim
    with claim(out, kind, overwrite=args.overwrite,
               command=" ".join(["bbw-mj", *getattr(args, "argv", [args.command])])) as folder:
        try:
            yield folder
        except OutputIOError:
            raise
        except OSError as err:
            raise OutputIOError(f"write the {kind} output", err.filename or folder.path,
                                err) from None


@contextlib.contextmanager
def _study(args, kind: str, name: str):
    """(claimed folder, its path, executor) of a sweep or an optimization: --out or
    ``runs/KIND-NAME``, refused early if busy or occupied; the executor is shut down at
    the end, whatever happens."""
    out = args.out if args.out is not None else f"runs/{kind}-{name}"
    _preflight(args, kind, out)          # the raw --out: an empty one is refused
    from bbw_mj.studies.executors import running
    with _claim(args, kind, out) as folder, running(_executor(args)) as ex:
        yield folder, Path(out), ex


def _commit(folder, files: dict) -> None:
    """Record the files the command wrote (inside the folder) and mark it complete."""
    names = [Path(p).name for p in files.values() if Path(p).parent == folder.path]
    folder.add(*names)
    folder.commit()


def _add_executor_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("execution")
    g.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes (default: every core; 0: in this process)")
    x = g.add_mutually_exclusive_group()
    x.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on an existing Dask cluster, e.g. tcp://10.0.0.5:8786 "
                        "(needs the 'dask' extra)")
    x.add_argument("--dask-local", type=int, default=None, metavar="N",
                   help="start a Dask LocalCluster of N worker processes on 127.0.0.1")
    x.add_argument("--threads", type=int, default=None, metavar="N",
                   help="N threads of this process (the compiled loop runs without the GIL)")


def _executor(args):
    from bbw_mj.studies.executors import make_executor
    return make_executor(args.workers, scheduler=args.scheduler, dask_local=args.dask_local,
                         threads=args.threads)


def _add_overrides(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", choices=("closed-loop", "quasi-static"), default=None,
                   help="override the definition's model")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="override the simulated time per case, s")
    p.add_argument("--physics-step", type=float, default=None, metavar="S",
                   help="override the physics step, s")


def _definition(args):
    from bbw_mj.studies.sweep.definition import load_sweep
    d = load_sweep(args.definition)
    changes = {k: v for k, v in (("model", args.model), ("duration", args.duration),
                                 ("physics_step", args.physics_step)) if v is not None}
    return dataclasses.replace(d, **changes) if changes else d


def _point_text(fields, values: dict) -> str:
    from bbw_mj.plots.units import display_scale
    parts = []
    for f in fields:
        s, unit = display_scale(f.path)
        parts.append(f"{f.path} = {values[f.path]:.6g}" + (f" ({values[f.path] * s:.4g} {unit})"
                                                          if unit else ""))
    return ", ".join(parts)


def cmd_compare(args) -> int:
    from bbw_mj.cli.common import controllers_and_options
    from bbw_mj.controllers.registry import closed_loop_entry
    _preflight(args, "compare", args.out)
    controllers, options = controllers_and_options(args)
    for spec in controllers:
        closed_loop_entry(spec)            # a bad spec fails before the folder is claimed
    if not args.kinematics_only:
        announce_compile("compare", controllers[0])
    from bbw_mj.feel.profile import load_feel_profile
    from bbw_mj.params.scenarios import load_scenario
    from bbw_mj.params.testbed import load_testbed, resolve_testbed_path
    from bbw_mj.studies.compare import compare_testbeds

    testbeds = [load_testbed(t) for t in args.testbeds]
    scenarios = [load_scenario(s) for s in (args.scenario or ["fast-apply"])]
    with _claim(args, "compare", args.out) as folder:
        from bbw_mj.studies.executors import running
        with (running(_executor(args)) if not args.kinematics_only
              else contextlib.nullcontext()) as ex:
            result = compare_testbeds(
                testbeds, scenarios, load_feel_profile(args.feel), folder.path, ex,
                controller=controllers, controller_options=options, setting=args.setting,
                duration=args.duration,
                physics_step=args.physics_step, control_period=1.0 / args.control_rate,
                seed=args.seed, simulate=not args.kinematics_only,
                testbed_files=[str(resolve_testbed_path(t)) for t in args.testbeds])
        _commit(folder, result.files)
    print(result.markdown, end="")
    for k, v in result.files.items():
        print(f"  {k}: {v}")
    return 0


def cmd_sweep(args) -> int:
    from bbw_mj.studies.sweep.runner import run_sweep
    d = _definition(args)
    with _study(args, "sweep", d.name) as (folder, out, ex):
        print(f"sweep '{d.name}': {d.n_cases} cases ({d.model}) on "
              f"{getattr(ex, 'description', type(ex).__name__)} -> {out}", file=sys.stderr)
        r = run_sweep(d, out, ex, logs=args.logs, progress=show_progress(args),
                      plots=not args.no_plots)
        _commit(folder, r.files)
    c = r.counts
    rows = [("cases", f"{sum(c.values())} ({r.evaluated} run now, {r.reused} reused)", ""),
            ("ok / invalid / diverged / error",
             f"{c['ok']} / {c['invalid']} / {c['diverged']} / {c['error']}", ""),
            ("wall time", f"{r.wall_s:.1f}", "s")]
    best = r.best
    if best is not None:
        rows.append(("best point", f"#{best['point_id']}: {_point_text(d.fields, best)}", ""))
        rows.append(("its objective J", f"{best['objective']:.6g}", ""))
    rows += [(k, str(v), "") for k, v in r.files.items()]
    print_rows(rows)
    failed = [row for row in r.rows if row["status"] != "ok"]
    for row in failed[:10]:
        print(f"  case {row['case_id']} ({row['scenario']}) {row['status']}: {row['reason']}")
    if len(failed) > 10:
        print(f"  … and {len(failed) - 10} more failed cases (see results.csv)")
    return 0


def cmd_optimize(args) -> int:
    from bbw_mj.studies.optimize import optimize
    d = _definition(args)
    with _study(args, "optimize", d.name) as (folder, out, ex):
        print(f"optimize '{d.name}' over {', '.join(f.path for f in d.fields)} ({d.model}) "
              f"on {getattr(ex, 'description', type(ex).__name__)} -> {out}", file=sys.stderr)
        r = optimize(d, ex, out, maxiter=args.maxiter, popsize=args.popsize, tol=args.tol,
                     seed=args.seed, polish=args.polish, progress=show_progress(args))
        _commit(folder, r.files)
    rows = [("best point", _point_text(d.fields, r.values), ""),
            ("objective J", f"{r.objective:.6g}", ""),
            ("candidates", f"{r.evaluations} run, {r.reused} reused, {r.generations} "
                           f"generations", ""),
            ("converged", f"{r.success}: {r.message}", ""),
            ("wall time", f"{r.wall_s:.1f}", "s")]
    for rec, sc in zip(r.records, d.scenarios):
        m = rec["metrics"]
        if rec["status"] == "ok":
            rows.append((f"{sc.name}: peak p1 / peak |U| / saturated",
                         f"{m['p1_max_Pa'] / 1e5:.1f} bar / {m['peak_valve_command']:.3f} / "
                         f"{m['saturation_time_s'] * 1e3:.1f} ms", ""))
    rows += [(k, str(v), "") for k, v in r.files.items()]
    print_rows(rows)
    print(f"  run it: bbw-mj run --testbed {r.files['testbed']}")
    return 0


def register(subparsers) -> None:
    """Add the compare, sweep and optimize subcommands to ``subparsers``."""
    p = subparsers.add_parser(
        "compare", help="testbeds and controllers side by side: metrics table, overlaid "
                        "plots, linkage schematic")
    p.add_argument("testbeds", nargs="+", metavar="TESTBED",
                   help="built-in names or TOML files: two or more, or one with two or "
                        "more --controller")
    p.add_argument("--scenario", action="append", default=None, metavar="NAME_OR_FILE",
                   help="scenario to run each testbed on; repeat for several "
                        "(default: fast-apply)")
    p.add_argument("--feel", default="conventional", metavar="NAME_OR_FILE",
                   help="pedal-feel profile (default: %(default)s)")
    add_controller_args(p, several=True)
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="simulated time, s (default: each scenario's)")
    p.add_argument("--physics-step", type=float, default=None, metavar="S",
                   help="physics step, s (default: the model's, 1e-5)")
    p.add_argument("--control-rate", type=float, default=10000.0, metavar="HZ",
                   help="controller rate, Hz (default: %(default)g)")
    p.add_argument("--seed", type=int, default=1, help="sensor-noise seed (realistic)")
    p.add_argument("--kinematics-only", action="store_true",
                   help="no simulation: linkage figures, pedal ratio and schematic only")
    add_out_args(p, "runs/compare", "output folder (default: %(default)s)")
    _add_executor_args(p)
    p.set_defaults(func=cmd_compare)

    p = subparsers.add_parser(
        "sweep", help="run a grid / Latin-hypercube sweep of testbed fields (resumable)")
    p.add_argument("definition", metavar="SWEEP.toml",
                   help="sweep definition (see models/sweeps/example.toml)")
    add_out_args(p, None, "output folder (default: runs/sweep-NAME); run again to resume "
                          "(an earlier sweep's finished cases are reused)")
    p.add_argument("--logs", action="store_true", help="write an MCAP log per case")
    p.add_argument("--no-plots", action="store_true", help="skip the maps and ranking plots")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_overrides(p)
    _add_executor_args(p)
    p.set_defaults(func=cmd_sweep)

    p = subparsers.add_parser(
        "optimize", help="minimize the sweep definition's objective (differential evolution); "
                         "write the best testbed")
    p.add_argument("definition", metavar="SWEEP.toml",
                   help="sweep definition: its fields' bounds are the search box")
    add_out_args(p, None, "output folder (default: runs/optimize-NAME); run again to resume "
                          "(an earlier search's evaluations are reused)")
    p.add_argument("--maxiter", type=int, default=30, help="generations (default: %(default)s)")
    p.add_argument("--popsize", type=int, default=10,
                   help="population per field (default: %(default)s)")
    p.add_argument("--tol", type=float, default=1e-3,
                   help="relative convergence tolerance (default: %(default)g)")
    p.add_argument("--seed", type=int, default=None,
                   help="search seed (default: the definition's sampling seed)")
    p.add_argument("--polish", action="store_true",
                   help="refine the best point with L-BFGS-B (smooth objectives only)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_overrides(p)
    _add_executor_args(p)
    p.set_defaults(func=cmd_optimize)
