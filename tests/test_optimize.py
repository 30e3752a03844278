"""Geometry optimization: differential evolution through the executor, against a fine grid.

The objective here is the quasi-static model (analytic kinematics and steady-flow
hydraulics along the desired fast-apply motion, ~4 ms per case), so a 21 × 21
grid and a full search fit in seconds; it goes through exactly the code path
of a closed-loop optimization (same definition, PointObjective, executor map,
records) with only the case model switched.  The problem: r1 and α with the
pressure, valve and pedal-ratio terms (targets 4.5 at rest, 6.0 at full
travel), whose optimum lies inside the box.
"""

from __future__ import annotations

import dataclasses
import json
import pickle

import numpy as np
import pytest

from bbw_mj.params.testbed import load_testbed
from bbw_mj.studies.executors import InProcessExecutor, make_executor
from bbw_mj.studies.optimize import Energy, PointObjective, optimize, point_objective
from bbw_mj.studies.sweep.cases import evaluate_case
from bbw_mj.studies.sweep.definition import FieldRange, SweepError, sweep_from_table
from bbw_mj.studies.sweep.objective import Objective
from bbw_mj.studies.sweep.runner import run_sweep

N_GRID = 21


def _problem(points=N_GRID):
    d = sweep_from_table({"name": "r1-alpha", "model": "quasi-static", "duration": 0.6,
                          "fields": [{"path": "geometry.r1", "low": 0.05, "high": 0.09,
                                      "points": points},
                                     {"path": "geometry.alpha", "low": -0.2, "high": 0.6,
                                      "points": points}]})
    return dataclasses.replace(d, objective=Objective(
        pressure_weight=1.0, valve_weight=1.0, saturation_weight=0.0, ratio_weight=10.0,
        ratio_rest=4.5, ratio_full=6.0))


@pytest.fixture(scope="module")
def pool():
    with make_executor(2) as ex:
        yield ex


@pytest.fixture(scope="module")
def grid_best(pool, tmp_path_factory):
    r = run_sweep(_problem(), tmp_path_factory.mktemp("grid"), pool, plots=False)
    assert r.counts["ok"] > 0.9 * N_GRID ** 2 and r.counts["invalid"] > 0   # a real boundary
    return r.best


def test_optimizer_lands_within_one_grid_step_of_the_grid_best(pool, grid_best, tmp_path):
    d = _problem()
    step = [(f.high - f.low) / (N_GRID - 1) for f in d.fields]
    # the grid optimum is interior: a search that only reaches the box corners fails
    for f, s in zip(d.fields, step):
        assert f.low + s <= grid_best[f.path] <= f.high - s
    r = optimize(d, pool, tmp_path, maxiter=40, popsize=10, tol=1e-6)
    for f, s in zip(d.fields, step):
        assert abs(r.values[f.path] - grid_best[f.path]) <= s, (f.path, r.values, grid_best)
    assert r.objective <= grid_best["objective"] + 1e-9
    assert r.evaluations > 100 and r.reused == 0


def test_best_testbed_file_is_ready_to_run(pool, tmp_path):
    d = _problem()
    r = optimize(d, pool, tmp_path, maxiter=3, popsize=5)
    tb = load_testbed(tmp_path / "best_testbed.toml")
    assert tb == r.testbed and tb.name == "reference-optimized"
    assert tb.geometry.r1 == r.values["geometry.r1"]
    assert tb.geometry.alpha == r.values["geometry.alpha"]
    assert tb.cylinder == d.base.cylinder          # unswept fields keep the base values
    # its J, recomputed from scratch, is the reported one
    tasks = d.point_tasks(tuple(r.values.values()))
    assert point_objective(d, tasks, [evaluate_case(t) for t in tasks]) == r.objective
    text = (tmp_path / "best_testbed.toml").read_text()
    assert text.startswith("# Optimized testbed") and "bbw-mj run --testbed" in text
    for name in ("optimize.json", "history.csv", "convergence.png", "optimize.toml"):
        assert (tmp_path / name).stat().st_size > 0
    assert len((tmp_path / "history.csv").read_text().splitlines()) == len(r.history) + 1


def test_search_is_identical_on_any_executor_and_resumes(pool, tmp_path):
    d = _problem()
    a = optimize(d, pool, tmp_path / "a", maxiter=4, popsize=6)
    b = optimize(d, InProcessExecutor(), tmp_path / "b", maxiter=4, popsize=6)
    assert a.values == b.values and a.objective == b.objective
    assert [h["objective"] for h in a.history] == [h["objective"] for h in b.history]
    again = optimize(d, pool, tmp_path / "a", maxiter=4, popsize=6)
    assert again.evaluations == 0 and again.reused == len(a.history)
    assert again.values == a.values


def test_log_scaled_fields_are_searched_in_log_space():
    d = dataclasses.replace(_problem(), fields=(
        FieldRange("cylinder.bore", 0.016, 0.04, scale="log"),
        FieldRange("geometry.r1", 0.05, 0.09)))
    obj = PointObjective(d)
    (lo, hi), _ = obj.bounds()
    assert (lo, hi) == (np.log(0.016), np.log(0.04))
    assert obj.values([np.log(0.02), 0.07]) == pytest.approx((0.02, 0.07))


def test_energy_carries_its_records_through_pickle():
    d = _problem()
    e = PointObjective(d)([0.07, 0.26])
    back = pickle.loads(pickle.dumps(e))
    assert float(back) == float(e)
    assert json.dumps(back.records) == json.dumps(e.records)     # NaN-aware equality
    assert isinstance(back, Energy) and back.records[0]["status"] == "ok"


def test_no_feasible_geometry_is_an_error(tmp_path):
    d = dataclasses.replace(_problem(), fields=(FieldRange("geometry.r1", 0.29, 0.3),
                                                FieldRange("geometry.alpha", 0.0, 0.1)))
    with pytest.raises(SweepError, match="no feasible geometry"):
        optimize(d, InProcessExecutor(), tmp_path, maxiter=2, popsize=5)


def test_cli_optimize(tmp_path, capsys):
    import tomli_w

    from bbw_mj.cli.main import main
    d = _problem()
    table = d.to_table()
    from bbw_mj.params.toml import tomlable
    (tmp_path / "p.toml").write_text(tomli_w.dumps(tomlable(table)))
    rc = main(["optimize", str(tmp_path / "p.toml"), "--workers", "0", "--maxiter", "3",
               "--popsize", "5", "--out", str(tmp_path / "o"), "--quiet"])
    out = capsys.readouterr().out
    assert rc == 0 and "best point" in out and "bbw-mj run --testbed" in out
    assert load_testbed(tmp_path / "o" / "best_testbed.toml").name == "reference-optimized"
