"""A self-contained interactive HTML review report of one log (no network).

The page (:mod:`bbw_mj.plots.interactive`) has a time slider that moves the to-scale
linkage schematic and a cursor over the position, error, pressure, valve and
force–travel plots; the metrics, events, provenance and the resolved parameters sit
beside them.  Everything comes from the log alone.
"""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np

from bbw_mj.logs.mcap import LogError
from bbw_mj.runs.spec import spec_from_log

#: Channels the page draws (besides the metrics, which use all of CHANNELS).
PAGE_CHANNELS = ("time", "pedal_angle", "pedal_travel", "pad_force_measured",
                 "piston_position", "piston_position_ref", "tracking_error", "p1", "p2",
                 "valve_command")
# (and ``feel_target``, computed from them with the feel profile: :func:`feel_target`)


def feel_target(channels: dict, profile) -> np.ndarray:
    """The feel's dynamic target per sample, N: eq. (1) at the measured pad travel and
    its rate, F_p − :func:`bbw_mj.loop.metrics.feel_force_residual` (the residual the
    metrics report; NaN where the pad moves slower than the residual's threshold, where
    eq. 1 admits any force between the static curves)."""
    from bbw_mj.loop.metrics import feel_force_residual
    f = np.asarray(channels["pad_force_measured"], dtype=float)
    if len(f) < 2:                      # no rate from one sample
        return np.full_like(f, np.nan)
    return f - feel_force_residual(channels, profile)


def with_feel_target(run, profile):
    """``run`` (a :class:`bbw_mj.plots.interactive.PageRun`) with its ``feel_target``."""
    from bbw_mj.plots.interactive import has_samples
    if profile is not None and has_samples(run):
        run.channels = {**run.channels, "feel_target": feel_target(run.channels, profile)}
    return run


def metrics_table(metrics: dict) -> str:
    """The metrics as HTML table rows (name, SI value)."""
    from bbw_mj.plots.units import display_scale
    rows = []
    for k, v in metrics.items():
        f, unit = display_scale(k)
        shown = f" ({v * f:.4g} {unit})" if unit and isinstance(v, float) else ""
        rows.append(f"<tr><td>{html.escape(k)}</td><td>{v:.6g}{shown}</td></tr>")
    return "\n".join(rows)


def read_for_report(log_path: str | Path, *, stream: bool = False):
    """(log decimated for the page, the metrics of all its samples): the log is read once
    as a stream, in memory flat in its length (:func:`bbw_mj.logs.decimated.read_decimated`)."""
    from bbw_mj.logs.decimated import read_decimated
    from bbw_mj.logs.mcap import LogData
    from bbw_mj.loop.metrics import ChannelMetrics
    acc = []

    def feed(s, cols):
        if not acc:                    # the attachments precede the samples
            spec = spec_from_log(LogData(s.path, {}, {}, s.attachments, s.metadata))
            acc.append(ChannelMetrics(spec.control_period, spec.feel))
        acc[0].add(cols)
    log = read_decimated(log_path, stream=stream, on_chunk=feed)
    return log, (acc[0].metrics() if acc else None)


def write_report(log_path: str | Path, out: str | Path | None = None, *, log=None,
                 metrics: dict | None = None) -> Path:
    """Write ``report.html`` beside the log (or to ``out``) from the log alone (``log``:
    the log already read, ``metrics``: its metrics when ``log`` is decimated; without
    ``log`` it is read by :func:`read_for_report`); a partial run's log (``*.partial``)
    is read as a stream and the report says it is partial."""
    from bbw_mj.loop.channels import CHANNELS
    from bbw_mj.loop.metrics import metrics_from_channels
    from bbw_mj.plots.interactive import PageRun, page_data, render_page
    from bbw_mj.runs.outdir import is_partial_log

    log_path = Path(log_path)
    partial = is_partial_log(log_path)
    if log is None:
        log, metrics = read_for_report(log_path, stream=partial)
    spec = spec_from_log(log)          # the attachments, checked as parameter files are
    if log.samples == 0:
        raise LogError(f"{log_path}: 0 samples (the run stopped before its first sample); "
                       "no report")
    profile = spec.feel
    ch = log.require(CHANNELS)
    if metrics is None:
        metrics = metrics_from_channels(ch, spec.control_period, profile)
    data = page_data([with_feel_target(PageRun(spec.testbed.name, spec.testbed,
                                               {k: ch[k] for k in PAGE_CHANNELS},
                                               log.status), profile)], profile)
    run_md = log.metadata.get("run", {})
    events = "".join(f"<li>t = {e['time']:.4f} s — <b>{html.escape(e['kind'])}</b>: "
                     f"{html.escape(e['message'])}</li>" for e in log.events)
    prov = "".join(f"<tr><td>{html.escape(k)}</td><td><code>{html.escape(v)}</code></td></tr>"
                   for k, v in run_md.items())
    partial_note = (" (<b>partial run</b>: its writer was killed or failed; the data end at "
                    "its last complete chunk)") if partial else ""
    header = f"""<h1>bbw-mj run report</h1>
<p>Log <code>{html.escape(str(log_path))}</code> —
status <b>{html.escape(log.status)}</b>{partial_note};
scenario <b>{html.escape(spec.scenario.name)}</b>,
controller <b>{html.escape(spec.controller)}</b>,
testbed <b>{html.escape(spec.testbed.name)}</b>, feel <b>{html.escape(profile.name)}</b>.</p>"""
    side = f"""{controller_section(log)}<h2>Metrics (SI units, from the log)</h2>
<table id="metrics">{metrics_table(metrics)}</table>
<h2>Events</h2><ul>{events}</ul>
<h2>Provenance</h2><table>{prov}</table>
<h2>Resolved parameters (params.toml)</h2><pre id="params">{html.escape(log.params_toml)}</pre>
<h2>Scenario (scenario.toml)</h2><pre>{html.escape(log.attachment_text('scenario.toml'))}</pre>"""
    doc = render_page(f"bbw-mj report: {log_path.name}", header, side, data)
    return _write_page(Path(out) if out else log_path.with_name("report.html"), doc)


def controller_section(log) -> str:
    """The report's table of a user's controller (the log's ``[controller]`` table: where
    it was resolved from, its class, name and parameters); '' for a built-in."""
    import html

    from bbw_mj.params.toml import parse_toml
    table = parse_toml(log.params_toml, f"{log.path}:params.toml").get("controller")
    if not isinstance(table, dict):
        return ""
    rows = [(k, v) for k, v in table.items() if k not in ("parameters", "params")]
    rows += [(f"parameter {k}", v) for k, v in (table.get("parameters") or {}).items()]
    if table.get("params") is not None:
        rows.append(("params array", ", ".join(f"{x:.6g}" for x in table["params"])))
    body = "".join(f"<tr><td>{html.escape(str(k))}</td><td><code>{html.escape(str(v))}</code>"
                   "</td></tr>" for k, v in rows)
    return f'<h2>Controller</h2><table id="controller">{body}</table>\n'


def _write_page(out: Path, doc: str) -> Path:
    """Write the page atomically; a folder as ``out`` or an OS error is one clear error."""
    from bbw_mj.logs.atomic import write_atomic
    from bbw_mj.runs.outdir import OutputFolderError, io_error
    if out.is_dir():
        raise OutputFolderError(f"--out {out} is a folder: give the report's file name, "
                                f"e.g. {out / 'report.html'}")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(out, doc)
    except OSError as err:
        raise io_error("write the report", out, err) from None
    return out


def write_compare_report(path: str | Path, scenario: str, page_runs: list, profile,
                         table_html: str, params: dict[str, str]) -> Path:
    """Write the interactive report of a comparison on one scenario: the testbeds' runs
    overlaid under one slider (a diverged run up to its last sample), one schematic per
    testbed (same scale), ``table_html``
    (the comparison table) and each testbed's parameters (``params``: label → TOML)."""
    from bbw_mj.plots.interactive import page_data, render_page

    data = page_data([with_feel_target(r, profile) for r in page_runs], profile)
    labels = ", ".join(html.escape(r.label) for r in page_runs)
    failed = "".join(f"<li><b>{html.escape(r.label)}</b>: {html.escape(r.status)}: "
                     f"{html.escape(r.reason)}</li>" for r in page_runs if r.status != "ok")
    header = f"""<h1>bbw-mj comparison report</h1>
<p>Scenario <b>{html.escape(scenario)}</b>, feel <b>{html.escape(profile.name)}</b>; testbeds
{labels}, overlaid.</p>{f'<ul>{failed}</ul>' if failed else ''}"""
    side = f"<h2>Comparison (readable units)</h2>{table_html}" + "".join(
        f"<h2>Testbed {html.escape(k)}</h2><pre>{html.escape(v)}</pre>" for k, v in params.items())
    return _write_page(Path(path), render_page(f"bbw-mj compare: {scenario}", header, side,
                                               data))
