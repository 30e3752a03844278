"""Geometry sweeps: many testbed variants on the same scenarios, compared by one objective.

A sweep varies dotted testbed fields (``geometry.r1``, ``cylinder.bore``, …)
over bounds, on a grid or a seeded Latin-hypercube sample, and runs every point
on every scenario; each *case* (one point on one scenario) is a pure function of
its inputs, so the same case gives the same record, bit for bit, in any process
and on any executor, and a sweep run again resumes.  Two models evaluate a case:
``closed-loop`` (the MuJoCo simulation with the controller) and ``quasi-static``
(no simulation, milliseconds per case, for screening).

* :mod:`.definition`: the TOML definition, its validation, the cases and their
  picklable inputs (:func:`~.definition.load_sweep`, :class:`~.definition.SweepDefinition`,
  :class:`~.definition.CaseTask`);
* :mod:`.cases`: one case, validated then evaluated into a record
  (:func:`~.cases.evaluate_case`);
* :mod:`.quasi_static`: the quasi-static model (the feel's desired motion through
  :mod:`bbw_mj.physics.quasi_static`);
* :mod:`.objective`: the objective J used for ranking and optimization;
* :mod:`.records`: the finished cases on disk (``cases/<hash>.json``, atomic);
* :mod:`.tables`: the results table, the points and their ranking;
* :mod:`.runner`: :func:`~.runner.run_sweep`, the resumable runner on an executor
  (:mod:`bbw_mj.studies.executors`) that writes the results.
"""
