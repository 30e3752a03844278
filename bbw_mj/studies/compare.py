"""Side-by-side comparison of testbeds and controllers on the same scenarios.

:func:`compare_testbeds` runs every testbed with every controller (two or more
columns: testbeds × controllers, each controller a spec of
:mod:`bbw_mj.controllers.registry`, a user's beside a built-in) on every scenario
(closed loop, through
an executor of :mod:`bbw_mj.studies.executors`, arrays kept for the plots) and writes

* ``compare.csv`` (SI) and ``compare.md`` (readable units): the linkage figures
  (pedal ratio over the travel, stroke used, mount, areas) and, per scenario,
  the run's metrics (peak and RMS tracking error, peak pressures, peak piston
  force, required flow, peak |U| and saturation time, stroke used);
* ``pedal_ratio.png``: pedal ratio against pad travel, overlaid;
* ``tracking_<scenario>.png`` and ``pressures_<scenario>.png``: tracking error and
  valve command, chamber pressures, overlaid;
* ``linkage.png``: a to-scale schematic of each linkage (hinge, lever, pad, rod
  eye, cylinder barrel, piston and rod, mount) at rest and at full travel;
* ``report_<scenario>.html``: the interactive report (:mod:`bbw_mj.runs.report`) of the
  testbeds on that scenario, overlaid under one time slider.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bbw_mj.controllers.registry import DEFAULT_CONTROLLER
from bbw_mj.errors import ParameterError, SimulationDiverged
from bbw_mj.feel.profile import FeelProfile, check_travel
from bbw_mj.params.fields import safe_name, slug
from bbw_mj.params.scenarios import Scenario
from bbw_mj.params.testbed import Testbed
from bbw_mj.physics.kinematics import linkage_figures
from bbw_mj.plots.compare import (
    plot_linkages,
    plot_pedal_ratio,
    plot_pressures,
    plot_tracking,
)

#: Channels a comparison keeps from each run.
KEPT_CHANNELS = ("time", "tracking_error", "p1", "p2", "valve_command", "pedal_travel",
                 "piston_position", "pedal_angle", "pad_force_measured", "piston_position_ref")


#: Linkage rows: (key of linkage_figures, label, SI unit, display factor, display unit).
LINKAGE_ROWS = (
    ("pedal_ratio_rest", "pedal ratio at rest", "1", 1.0, ""),
    ("pedal_ratio_mid", "pedal ratio at half travel", "1", 1.0, ""),
    ("pedal_ratio_full", "pedal ratio at full travel", "1", 1.0, ""),
    ("stroke_used_m", "stroke used over the travel", "m", 1e3, "mm"),
    ("stroke_margin_m", "closest approach to an end stop", "m", 1e3, "mm"),
    ("mount_x_m", "cylinder mount C, x", "m", 1e3, "mm"),
    ("mount_z_m", "cylinder mount C, z", "m", 1e3, "mm"),
    ("A1_m2", "cap-side area A1", "m²", 1e6, "mm²"),
    ("A2_m2", "rod-side area A2", "m²", 1e6, "mm²"),
)


#: Run rows: (metric key or derived name, label, SI unit, display factor, display unit).
RUN_ROWS = (
    ("peak_piston_error_m", "peak tracking error", "m", 1e3, "mm"),
    ("rms_piston_error_m", "RMS tracking error", "m", 1e3, "mm"),
    ("p1_max_Pa", "peak p1", "Pa", 1e-5, "bar"),
    ("p2_max_Pa", "peak p2", "Pa", 1e-5, "bar"),
    ("peak_piston_force_N", "peak piston force", "N", 1.0, "N"),
    ("peak_flow_m3ps", "required flow (peak)", "m³/s", 6e4, "L/min"),
    ("peak_valve_command", "peak |U|", "1", 1.0, ""),
    ("saturation_time_s", "valve saturated", "s", 1e3, "ms"),
    ("stroke_run_m", "stroke used in the run", "m", 1e3, "mm"),
)


@dataclass(frozen=True)
class CompareTask:
    """One testbed on one scenario (picklable)."""

    label: str
    testbed: Testbed
    feel: FeelProfile
    scenario: Scenario
    controller: str = DEFAULT_CONTROLLER  #: a controller spec
    setting: str = "ideal"
    control_period: float = 1e-4          #: s
    physics_step: float | None = None     #: s
    duration: float | None = None         #: s
    seed: int = 1
    controller_options: dict = field(default_factory=dict)   #: over the registry's


@dataclass
class CompareRun:
    """A run's outcome: status, metrics and the kept channels (SI)."""

    label: str
    scenario: str
    status: str
    reason: str
    metrics: dict = field(default_factory=dict)
    channels: dict = field(default_factory=dict)


class _Kept:
    """A loop sink keeping :data:`KEPT_CHANNELS` of every sample it is handed, so a run
    that diverges keeps its samples up to the divergence."""

    def __init__(self):
        from bbw_mj.loop.channels import CHANNELS
        self._cols = [list(CHANNELS).index(k) for k in KEPT_CHANNELS]
        self._blocks: list[np.ndarray] = []

    def start(self, info: dict) -> None:
        self._blocks = []

    def sample(self, index: int, values: dict, terms: dict) -> None:
        self._blocks.append(np.array([[values[k] for k in KEPT_CHANNELS]], dtype=float))

    def samples(self, start: int, rows, terms, terms_of) -> None:
        self._blocks.append(np.array(rows[:, self._cols], dtype=float))

    def finish(self, status: str, message: str = "") -> None:
        pass

    def channels(self) -> dict:
        rows = (np.concatenate(self._blocks) if self._blocks
                else np.zeros((0, len(KEPT_CHANNELS))))
        return {k: rows[:, j].copy() for j, k in enumerate(KEPT_CHANNELS)}


def run_compare_task(task: CompareTask) -> CompareRun:
    """Simulate one testbed on one scenario; a failure is returned, never raised (a
    divergence with the channels up to it)."""
    from bbw_mj.runs.spec import RunSpec
    kept = _Kept()
    try:
        spec = RunSpec.for_setting(task.testbed, task.feel, task.scenario,
                                   controller=task.controller, setting=task.setting,
                                   seed=task.seed, control_period=task.control_period,
                                   physics_step=task.physics_step, duration=task.duration,
                                   controller_options=task.controller_options)
        result = spec.simulate(sinks=[kept], record=False)
    except SimulationDiverged as err:
        return CompareRun(task.label, task.scenario.name, "diverged", str(err),
                          channels=kept.channels())
    except ParameterError as err:
        return CompareRun(task.label, task.scenario.name, "invalid", str(err))
    except Exception as err:  # noqa: BLE001 - reported in the table, never fatal
        return CompareRun(task.label, task.scenario.name, "error", f"{type(err).__name__}: {err}")
    m = dict(result.metrics)
    m["stroke_run_m"] = m["stroke_max_m"] - m["stroke_min_m"]
    return CompareRun(task.label, task.scenario.name, "ok", "", m, kept.channels())


@dataclass
class CompareResult:
    """Table rows, runs and written files of a comparison."""

    labels: list[str]
    rows: list[dict]                 #: quantity, unit, scenario, one value (SI) per label
    runs: list[CompareRun]
    files: dict[str, Path]
    markdown: str


def unique_labels(testbeds: list[Testbed], controllers: list[str] | None = None) -> list[str]:
    """Column labels, made distinct with #2, #3 … where they repeat: the testbeds' names
    (one controller), the controllers' (one testbed, several controllers) or
    ``testbed / controller``; ``controllers`` one per testbed entry (a file or module
    spec is labelled by its class name)."""
    names = [tb.name for tb in testbeds]
    if controllers is not None and len(set(controllers)) > 1:
        short = [c.rpartition(":")[2] or c for c in controllers]
        names = short if len(set(names)) == 1 else [f"{n} / {c}" for n, c in zip(names, short)]
    seen: dict[str, int] = {}
    out = []
    for name in names:
        seen[name] = seen.get(name, 0) + 1
        out.append(name if seen[name] == 1 else f"{name}#{seen[name]}")
    return out


def compare_testbeds(testbeds: list[Testbed], scenarios: list[Scenario], feel: FeelProfile,
                     out: str | Path, executor=None, *,
                     controller: str | list[str] = DEFAULT_CONTROLLER,
                     setting: str = "ideal", duration: float | None = None,
                     physics_step: float | None = None, control_period: float = 1e-4,
                     seed: int = 1, simulate: bool = True,
                     testbed_files=None, controller_options=None) -> CompareResult:
    """Compare ``testbeds`` with ``controller`` (a spec, or a list of specs) on
    ``scenarios``: one column per testbed and controller, two or more; write the files
    into ``out``.

    ``controller_options``: one dict of options per controller (default none), over
    the registry's for the plant and case.  Every controller spec is resolved and its
    options checked before any run.
    ``testbed_files``: the testbeds' files, named in an error about one of them.

    ``simulate=False`` skips the runs (linkage figures, pedal-ratio plot and
    schematic only).  Runs go through ``executor.submit`` (default: in this process).
    """
    controllers = [controller] if isinstance(controller, str) else list(controller)
    options = list(controller_options) if controller_options is not None else \
        [{} for _ in controllers]
    if not controllers or len(options) != len(controllers):
        raise ParameterError("controller_options", len(options),
                             f"one dict per controller ({len(controllers)})")
    if len(testbeds) * len(controllers) < 2 or not testbeds:
        raise ParameterError("testbeds", len(testbeds), "two or more testbeds, or one testbed "
                             "and two or more controllers", "nothing to compare")
    if simulate:
        from bbw_mj.controllers.registry import check_options, closed_loop_entry
        for c, o in zip(controllers, options):
            check_options(c, o)
        # a file spec made absolute: a worker process resolves the same file
        specs = [closed_loop_entry(c).identity.get("canonical", c) for c in controllers]
    else:
        specs = list(controllers)
    # one column per (testbed, controller)
    columns = [(i, tb, c, o) for i, tb in enumerate(testbeds)
               for c, o in zip(specs, options)]
    testbed_files = [testbed_files[i] for i, *_ in columns] if testbed_files else None
    testbeds = [tb for _, tb, _, _ in columns]
    for i, tb in enumerate(testbeds):
        if simulate:
            check_travel(feel, tb, testbed_files[i] if testbed_files else None)
    # Scenario names become file names (tracking_NAME.png): one safe component each, distinct.
    stems = {sc.name: safe_name(slug(sc.name), "scenario name") for sc in scenarios}
    if len(set(stems.values())) != len(scenarios):
        raise ParameterError("scenarios", [sc.name for sc in scenarios],
                             "names that stay distinct as file names", "duplicate")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    labels = unique_labels(testbeds, [c for _ in range(len(testbeds) // len(controllers))
                                      for c in controllers])
    runs: list[CompareRun] = []
    if simulate:
        from bbw_mj.studies.executors import InProcessExecutor
        ex = executor if executor is not None else InProcessExecutor()
        tasks = [CompareTask(lab, tb, feel, sc, c, setting, control_period,
                             physics_step, duration, seed, dict(o))
                 for sc in scenarios for lab, (_, tb, c, o) in zip(labels, columns)]
        futures = [ex.submit(run_compare_task, t) for t in tasks]
        runs = [f.result() for f in futures]
    rows = table(labels, testbeds, scenarios if simulate else [], runs)
    files = {"csv": out / "compare.csv", "markdown": out / "compare.md"}
    files["csv"].write_text(rows_csv(labels, rows), encoding="utf-8")
    md = markdown(labels, rows, runs)
    files["markdown"].write_text(md, encoding="utf-8")
    files["pedal_ratio"] = plot_pedal_ratio(labels, testbeds, out / "pedal_ratio.png")
    files["linkage"] = plot_linkages(labels, testbeds, out / "linkage.png")
    for sc in (scenarios if simulate else []):
        mine = [r for r in runs if r.scenario == sc.name]
        stem = stems[sc.name]
        files[f"tracking_{sc.name}"] = plot_tracking(mine, out / f"tracking_{stem}.png", sc.name)
        files[f"pressures_{sc.name}"] = plot_pressures(mine, out / f"pressures_{stem}.png",
                                                       sc.name)
        files[f"report_{sc.name}"] = _report(labels, testbeds, rows, mine, sc.name, feel,
                                             out / f"report_{stem}.html")
    return CompareResult(labels, rows, runs, files, md)


def _report(labels, testbeds, rows, runs, scenario, feel, path) -> Path:
    """The interactive report of one scenario (testbeds overlaid)."""
    import html

    import tomli_w

    from bbw_mj.params.toml import to_toml_table, tomlable
    from bbw_mj.plots.interactive import PageRun
    from bbw_mj.runs.report import write_compare_report
    by = {r.label: r for r in runs}
    page_runs = [PageRun(lab, tb, by[lab].channels, by[lab].status, by[lab].reason)
                 for lab, tb in zip(labels, testbeds)]
    mine = [r for r in rows if r["scenario"] in ("", scenario)]
    head = "".join(f"<th>{html.escape(lab)}</th>" for lab in labels)
    body = "".join(
        f"<tr><td>{html.escape(r['quantity'])}"
        f"{' [' + html.escape(r['display_unit']) + ']' if r['display_unit'] else ''}</td>"
        + "".join(f"<td>{html.escape(_fmt(r[lab], r['factor']))}</td>" for lab in labels)
        + "</tr>" for r in mine)
    table_html = f'<table id="compare-table"><tr><th>quantity</th>{head}</tr>{body}</table>'
    params = {lab: tomli_w.dumps(tomlable(to_toml_table(tb))) for lab, tb in zip(labels, testbeds)}
    return write_compare_report(path, scenario, page_runs, feel, table_html, params)


def table(labels, testbeds, scenarios, runs) -> list[dict]:
    """Rows: linkage figures per testbed, then the run metrics per scenario (SI)."""
    rows = []
    figs = [linkage_figures(tb) for tb in testbeds]
    for key, label, unit, f, du in LINKAGE_ROWS:
        rows.append({"quantity": label, "key": key, "unit": unit, "scenario": "",
                     "factor": f, "display_unit": du,
                     **{lab: fig[key] for lab, fig in zip(labels, figs)}})
    by = {(r.label, r.scenario): r for r in runs}
    for sc in scenarios:
        rows.append({"quantity": "status", "key": "status", "unit": "", "scenario": sc.name,
                     "factor": None, "display_unit": "",
                     **{lab: by[(lab, sc.name)].status for lab in labels}})
        for key, label, unit, f, du in RUN_ROWS:
            rows.append({"quantity": label, "key": key, "unit": unit, "scenario": sc.name,
                         "factor": f, "display_unit": du,
                         **{lab: by[(lab, sc.name)].metrics.get(key) for lab in labels}})
    return rows


def rows_csv(labels, rows) -> str:
    """CSV in SI units: quantity, key, unit, scenario, one column per testbed."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["quantity", "key", "unit", "scenario", *labels])
    for r in rows:
        w.writerow([r["quantity"], r["key"], r["unit"], r["scenario"],
                    *["" if r[lab] is None else (repr(r[lab]) if isinstance(r[lab], float)
                                                 else r[lab]) for lab in labels]])
    return buf.getvalue()


def _fmt(v, factor) -> str:
    if v is None:
        return "–"
    if isinstance(v, str) or factor is None:
        return str(v)
    x = v * factor
    if not math.isfinite(x):
        return str(x)
    return f"{x:.4g}"


def markdown(labels, rows, runs) -> str:
    """The table in readable units (mm, bar, L/min, ms) as Markdown."""
    lines = ["| quantity | scenario | " + " | ".join(labels) + " |",
             "|---|---|" + "---|" * len(labels)]
    for r in rows:
        unit = f" [{r['display_unit']}]" if r["display_unit"] else ""
        q = r["quantity"].replace("|", "\\|")
        lines.append(f"| {q}{unit} | {r['scenario'] or 'all'} | "
                     + " | ".join(_fmt(r[lab], r["factor"]) for lab in labels) + " |")
    failed = [r for r in runs if r.status != "ok"]
    for r in failed:
        lines.append(f"\n{r.label} on {r.scenario}: {r.status}: {r.reason}")
    return "\n".join(lines) + "\n"
