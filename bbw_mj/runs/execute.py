"""One headless run into a folder: the MCAP log, ``summary.json`` and the review plots.

:func:`execute` runs a :class:`~bbw_mj.runs.spec.RunSpec` with the MCAP writer
as a sink of the loop (model, parameters and scenario attached), then writes
the summary and the plots.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import tomli_w

from bbw_mj.runs.spec import RunSpec


@dataclass
class RunOutput:
    """What :func:`execute` wrote and measured."""

    folder: Path
    log: Path
    summary: Path
    plots: dict
    metrics: dict
    status: str
    message: str = ""


def execute(spec: RunSpec, out: str | Path, *, progress=None, plots: bool = True,
            argv=None, log_name: str = "run.mcap") -> RunOutput:
    """Run ``spec``; write ``run.mcap``, ``summary.json`` and the plots into ``out``.

    Without plots no arrays are kept (memory flat in the run's length); the
    plots can be made later from the log (``bbw-mj plot``).

    On a divergence the log is finished with the diagnostic and ``summary.json``
    records it; the :class:`SimulationDiverged` is then re-raised.
    """
    from bbw_mj.errors import SimulationDiverged
    from bbw_mj.logs.mcap import McapSink
    from bbw_mj.runs.provenance import provenance
    from bbw_mj.loop.channels import CHANNELS
    from bbw_mj.loop.metrics import compute_metrics
    from bbw_mj.rig.spec import model_xml
    from bbw_mj.runs.validity import RunGuard

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    params, scenario_table = spec.to_tables()
    attachments = {
        "model.xml": ("application/xml", model_xml(spec.testbed, scene=False,
                                                   timestep=params["run"]["physics_step"]).encode()),
        "params.toml": ("application/toml", tomli_w.dumps(params).encode()),
        "scenario.toml": ("application/toml", tomli_w.dumps(scenario_table).encode()),
    }
    log_path = out / log_name
    sink = McapSink(log_path, units=CHANNELS, attachments=attachments,
                    metadata=provenance(spec.sensors.seed, argv))
    guard = RunGuard(spec, sink)         # validity warnings into /events and the summary
    sinks = [sink, guard] + ([progress] if progress is not None else [])
    status, message, metrics = "ok", "", {}
    result = None
    try:
        result = spec.simulate(sinks=sinks, record=plots)
        metrics = compute_metrics(result, spec.feel)
    except SimulationDiverged as err:
        status, message = "diverged", str(err)
        raise
    finally:
        summary = {"status": status, "message": message, "log": str(log_path),
                   "metrics": metrics, "run": params["run"],
                   "testbed": spec.testbed.name, "feel": spec.feel.name,
                   "scenario": spec.scenario.name,
                   "warnings": guard.warnings(result)}
        (out / "summary.json").write_text(json.dumps(summary, indent=1, default=_json_default))
    written = {}
    if plots and result is not None:
        from bbw_mj.plots.review import review_plots
        written = review_plots(result.channels, spec.feel, out,
                               title=f"{spec.scenario.name}, {spec.controller}")
    return RunOutput(out, log_path, out / "summary.json", written, metrics, status, message)


def _json_default(x):
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return str(x)
