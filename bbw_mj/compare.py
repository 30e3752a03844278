"""Side-by-side comparison of two or more testbeds on the same scenarios.

:func:`compare_testbeds` runs every testbed on every scenario (closed loop, through
an executor of :mod:`bbw_mj.executors`, arrays kept for the plots) and writes

* ``compare.csv`` (SI) and ``compare.md`` (readable units): the linkage figures
  (pedal ratio over the travel, stroke used, mount, areas) and, per scenario,
  the run's metrics (peak and RMS tracking error, peak pressures, peak piston
  force, required flow, peak |U| and saturation time, stroke used);
* ``pedal_ratio.png``: pedal ratio against pad travel, overlaid;
* ``tracking_<scenario>.png`` and ``pressures_<scenario>.png``: tracking error and
  valve command, chamber pressures, overlaid;
* ``linkage.png``: a to-scale schematic of each linkage (hinge, lever, pad, rod
  eye, cylinder barrel, piston and rod, mount) at rest and at full travel.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ParameterError, SimulationDiverged
from .feel_profile import FeelProfile
from .kinematics import LeverKinematics
from .params import Testbed
from .scenarios import Scenario
from .sweep import linkage_figures

#: Channels a comparison keeps from each run.
KEPT_CHANNELS = ("time", "tracking_error", "p1", "p2", "valve_command", "pedal_travel",
                 "piston_position")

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
    controller: str = "feedback-linearization"
    setting: str = "ideal"
    control_period: float = 1e-4          #: s
    physics_step: float | None = None     #: s
    duration: float | None = None         #: s
    seed: int = 1


@dataclass
class CompareRun:
    """A run's outcome: status, metrics and the kept channels (SI)."""

    label: str
    scenario: str
    status: str
    reason: str
    metrics: dict = field(default_factory=dict)
    channels: dict = field(default_factory=dict)


def run_compare_task(task: CompareTask) -> CompareRun:
    """Simulate one testbed on one scenario; a failure is returned, never raised."""
    from .sim import simulate
    from .sweep import run_spec_for
    try:
        spec = run_spec_for(task.testbed, task.feel, task.scenario, controller=task.controller,
                            setting=task.setting, control_period=task.control_period,
                            physics_step=task.physics_step, duration=task.duration,
                            seed=task.seed)
        result = simulate(spec.testbed, spec.feel, spec.scenario, spec.build_controller(),
                          control_period=spec.control_period, physics_step=spec.physics_step,
                          sensors=spec.sensors, duration=spec.duration,
                          controller_testbed=spec.controller_model, record=True)
    except SimulationDiverged as err:
        return CompareRun(task.label, task.scenario.name, "diverged", str(err))
    except ParameterError as err:
        return CompareRun(task.label, task.scenario.name, "invalid", str(err))
    except Exception as err:  # noqa: BLE001 - reported in the table, never fatal
        return CompareRun(task.label, task.scenario.name, "error", f"{type(err).__name__}: {err}")
    m = dict(result.metrics)
    m["stroke_run_m"] = m["stroke_max_m"] - m["stroke_min_m"]
    return CompareRun(task.label, task.scenario.name, "ok", "", m,
                      {k: np.asarray(result.channels[k]) for k in KEPT_CHANNELS})


@dataclass
class CompareResult:
    """Table rows, runs and written files of a comparison."""

    labels: list[str]
    rows: list[dict]                 #: quantity, unit, scenario, one value (SI) per label
    runs: list[CompareRun]
    files: dict[str, Path]
    markdown: str


def unique_labels(testbeds: list[Testbed]) -> list[str]:
    """Testbed names, made distinct with #2, #3 … where they repeat."""
    seen: dict[str, int] = {}
    out = []
    for tb in testbeds:
        seen[tb.name] = seen.get(tb.name, 0) + 1
        out.append(tb.name if seen[tb.name] == 1 else f"{tb.name}#{seen[tb.name]}")
    return out


def compare_testbeds(testbeds: list[Testbed], scenarios: list[Scenario], feel: FeelProfile,
                     out: str | Path, executor=None, *, controller: str = "feedback-linearization",
                     setting: str = "ideal", duration: float | None = None,
                     physics_step: float | None = None, control_period: float = 1e-4,
                     seed: int = 1, simulate: bool = True) -> CompareResult:
    """Compare ``testbeds`` (two or more) on ``scenarios``; write the files into ``out``.

    ``simulate=False`` skips the runs (linkage figures, pedal-ratio plot and
    schematic only).  Runs go through ``executor.submit`` (default: in this process).
    """
    if len(testbeds) < 2:
        raise ParameterError("testbeds", len(testbeds), "two or more testbeds",
                             "nothing to compare")
    for tb in testbeds:
        if simulate and feel.s_max > tb.geometry.travel_max + 1e-12:
            raise ParameterError("feel.s_max", feel.s_max,
                                 f"<= travel_max = {tb.geometry.travel_max:g} m of testbed "
                                 f"'{tb.name}'", f"profile '{feel.name}' needs more travel")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    labels = unique_labels(testbeds)
    runs: list[CompareRun] = []
    if simulate:
        from .executors import InProcessExecutor
        ex = executor if executor is not None else InProcessExecutor()
        tasks = [CompareTask(lab, tb, feel, sc, controller, setting, control_period,
                             physics_step, duration, seed)
                 for sc in scenarios for lab, tb in zip(labels, testbeds)]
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
        slug = "".join(c if c.isalnum() or c in "-_" else "_" for c in sc.name)
        files[f"tracking_{sc.name}"] = plot_tracking(mine, out / f"tracking_{slug}.png", sc.name)
        files[f"pressures_{sc.name}"] = plot_pressures(mine, out / f"pressures_{slug}.png",
                                                       sc.name)
    return CompareResult(labels, rows, runs, files, md)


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


# --------------------------------------------------------------------------------------
# Plots
# --------------------------------------------------------------------------------------
def _colors(n):
    from matplotlib import colormaps
    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def plot_pedal_ratio(labels, testbeds, path) -> Path:
    """Pedal ratio r2/|J| against pad travel (mm), one curve per testbed."""
    from .plots import _plt, _save
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    for lab, tb, c in zip(labels, testbeds, _colors(len(labels))):
        kin = LeverKinematics.from_testbed(tb)
        phi = np.linspace(0.0, tb.geometry.phi_max, 301)
        ax.plot(tb.geometry.r2 * phi * 1e3, kin.pedal_ratio(phi), color=c, lw=1.5, label=lab)
    ax.set_xlabel("pad travel s [mm]")
    ax.set_ylabel("pedal ratio r2/|J| [1]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Pedal ratio over the travel", fontsize=10)
    return _save(fig, path)


def plot_tracking(runs: list[CompareRun], path, scenario: str) -> Path:
    """Tracking error s_kd − s_k (upper) and valve command (lower), overlaid."""
    from .plots import _plt, _save
    plt = _plt()
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 5.2), dpi=120, sharex=True)
    for r, c in zip(runs, _colors(len(runs))):
        if r.status != "ok":
            a1.plot([], [], color=c, label=f"{r.label} ({r.status})")
            continue
        ch = r.channels
        a1.plot(ch["time"], ch["tracking_error"] * 1e3, color=c, lw=1.0, label=r.label)
        a2.plot(ch["time"], ch["valve_command"], color=c, lw=0.9)
    a1.set_ylabel("tracking error [mm]")
    a1.legend(fontsize=8)
    a1.grid(alpha=0.3)
    a2.set_ylabel("valve command U [1]")
    a2.set_xlabel("time [s]")
    a2.grid(alpha=0.3)
    a1.set_title(f"Tracking error and valve — {scenario}", fontsize=10)
    return _save(fig, path)


def plot_pressures(runs: list[CompareRun], path, scenario: str) -> Path:
    """Chamber pressures p1 (solid) and p2 (dashed), overlaid."""
    from .plots import _plt, _save
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    for r, c in zip(runs, _colors(len(runs))):
        if r.status != "ok":
            ax.plot([], [], color=c, label=f"{r.label} ({r.status})")
            continue
        ch = r.channels
        ax.plot(ch["time"], ch["p1"] / 1e5, color=c, lw=1.1, label=f"{r.label} p1")
        ax.plot(ch["time"], ch["p2"] / 1e5, color=c, lw=1.0, ls="--", label=f"{r.label} p2")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("pressure [bar]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(f"Chamber pressures — {scenario}", fontsize=10)
    return _save(fig, path)


def linkage_outline(testbed: Testbed, phi: float) -> dict[str, np.ndarray]:
    """Points and polygons (x, z in m) of the linkage drawn at pedal angle φ (rad).

    The barrel runs from the mount C towards the rod eye over the closed length
    B = l_c0 − s_k0 (eye-to-eye with the rod fully in); the piston sits
    B − L + s_k from C and the rod, of length L, joins it to the eye E.
    """
    kin = LeverKinematics.from_testbed(testbed)
    c = testbed.cylinder
    O = np.zeros(2)
    E = kin.rod_eye(phi)
    P = kin.pad(phi)
    C = kin.mount
    d = float(np.linalg.norm(E - C))
    u = (E - C) / d
    n = np.array([-u[1], u[0]])
    B = kin.closed_length
    s_k = d - B
    wall = 0.15 * c.bore
    half = 0.5 * c.bore + wall

    def rect(start, length, half_width):
        a, b = start, start + length * u
        return np.array([a + half_width * n, b + half_width * n, b - half_width * n,
                         a - half_width * n, a + half_width * n])

    piston_at = C + (B - c.stroke + s_k) * u
    return {"O": O, "E": E, "pad": P, "C": C, "lever": np.array([O, P]),
            "barrel": rect(C, B, half), "bore": rect(C + wall * u, B - wall, 0.5 * c.bore),
            "piston": rect(piston_at - 0.004 * u, 0.008, 0.5 * c.bore),
            "rod": rect(piston_at, c.stroke, 0.5 * c.rod), "s_k": np.array([s_k])}


def plot_linkages(labels, testbeds, path) -> Path:
    """To-scale schematic of each linkage at rest (solid) and at full travel (faded).

    All panels share one scale (mm, equal aspect): sizes compare directly.
    """
    from .plots import _plt, _save
    plt = _plt()
    n = len(testbeds)
    ncol = min(n, 3)
    nrow = math.ceil(n / ncol)
    outlines = [(linkage_outline(tb, 0.0), linkage_outline(tb, tb.geometry.phi_max))
                for tb in testbeds]
    pts = np.concatenate([np.concatenate([o["barrel"], o["lever"], o["rod"]])
                          for pair in outlines for o in pair]) * 1e3
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = 0.08 * (hi - lo).max()
    fig, axes = plt.subplots(nrow, ncol, figsize=(5.2 * ncol, 4.6 * nrow), dpi=120,
                             squeeze=False)
    for ax, lab, tb, (rest, full) in zip(axes.flat, labels, testbeds, outlines):
        for o, alpha, ls in ((full, 0.35, "--"), (rest, 1.0, "-")):
            k = 1e3
            ax.fill(*(o["barrel"] * k).T, color="0.75", alpha=alpha, lw=0)
            ax.fill(*(o["bore"] * k).T, color="#f3e6b3", alpha=alpha, lw=0)
            ax.fill(*(o["rod"] * k).T, color="0.35", alpha=alpha, lw=0)
            ax.fill(*(o["piston"] * k).T, color="0.15", alpha=alpha, lw=0)
            ax.plot(*(o["lever"] * k).T, color="tab:blue", lw=3.0, alpha=alpha, ls=ls,
                    solid_capstyle="round")
            ax.plot(*(o["E"] * k), "o", color="tab:red", ms=5, alpha=alpha)
            ax.plot(*(o["pad"] * k), "s", color="tab:blue", ms=7, alpha=alpha)
        ax.plot(0, 0, "^", color="k", ms=9)
        ax.plot(*(rest["C"] * 1e3), "^", color="k", ms=9)
        g = tb.geometry
        arc = np.linspace(0.0, g.phi_max, 40)
        ax.plot(g.r2 * np.sin(arc) * 1e3, -g.r2 * np.cos(arc) * 1e3, ":", color="tab:blue",
                lw=0.8)
        ax.annotate("O", (0, 0), textcoords="offset points", xytext=(-10, 4), fontsize=8)
        ax.annotate("C", tuple(rest["C"] * 1e3), textcoords="offset points", xytext=(4, -12),
                    fontsize=8)
        ax.annotate("E", tuple(rest["E"] * 1e3), textcoords="offset points", xytext=(-12, -4),
                    fontsize=8, color="tab:red")
        warn = ""
        kin = LeverKinematics.from_testbed(tb)
        if kin.closed_length <= tb.cylinder.stroke:
            warn = "\n(closed length ≤ stroke: no real cylinder fits)"
        ax.set_title(f"{lab}: r1 {g.r1 * 1e3:.0f}, r2 {g.r2 * 1e3:.0f} mm, "
                     f"α {math.degrees(g.alpha):.1f}°, bore {tb.cylinder.bore * 1e3:.0f} mm"
                     f"{warn}", fontsize=8)
        ax.set_xlim(lo[0] - pad, hi[0] + pad)
        ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_aspect("equal")
        ax.grid(alpha=0.25)
        ax.set_xlabel("x [mm] (forward)")
        ax.set_ylabel("z [mm] (up)")
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle("Linkages to scale: at rest (solid) and at full travel (faded)", fontsize=10)
    return _save(fig, path)
