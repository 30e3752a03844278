"""A self-contained HTML review report of one log (plots embedded, no network)."""

from __future__ import annotations

import base64
import html
import tempfile
from pathlib import Path

from bbw_mj.logs.mcap import LogError, read_log
from bbw_mj.runs.spec import spec_from_log


def _metrics_rows(metrics: dict) -> str:
    rows = []
    for k, v in metrics.items():
        rows.append(f"<tr><td>{html.escape(k)}</td><td>{v:.6g}</td></tr>")
    return "\n".join(rows)


def write_report(log_path: str | Path, out: str | Path | None = None, *, log=None) -> Path:
    """Write ``report.html`` beside the log (or to ``out``) from the log alone (``log``:
    the log already read); a partial run's log (``*.partial``) is read as a stream and
    the report says it is partial."""
    from bbw_mj.logs.atomic import write_atomic
    from bbw_mj.loop.channels import CHANNELS
    from bbw_mj.runs.outdir import is_partial_log
    from bbw_mj.loop.metrics import metrics_from_channels
    from bbw_mj.plots.review import review_plots

    log_path = Path(log_path)
    partial = is_partial_log(log_path)
    log = log if log is not None else read_log(log_path, stream=partial)
    spec = spec_from_log(log)          # the attachments, checked as parameter files are
    if log.samples == 0:
        raise LogError(f"{log_path}: 0 samples (the run stopped before its first sample); "
                       "no report")
    profile = spec.feel
    ch = log.require(CHANNELS)
    metrics = metrics_from_channels(ch, spec.control_period, profile)
    with tempfile.TemporaryDirectory() as tmp:
        plots = review_plots(ch, profile, tmp, title=spec.controller)
        images = {k: base64.b64encode(Path(p).read_bytes()).decode() for k, p in plots.items()}
    run_md = log.metadata.get("run", {})
    events = "".join(f"<li>t = {e['time']:.4f} s — <b>{html.escape(e['kind'])}</b>: "
                     f"{html.escape(e['message'])}</li>" for e in log.events)
    figs = "".join(f'<figure><img alt="{k}" src="data:image/png;base64,{v}"><figcaption>{k}'
                   f"</figcaption></figure>" for k, v in images.items())
    prov = "".join(f"<tr><td>{html.escape(k)}</td><td><code>{html.escape(v)}</code></td></tr>"
                   for k, v in run_md.items())
    partial_note = (" (<b>partial run</b>: its writer was killed or failed; the data end at "
                    "its last complete chunk)") if partial else ""
    doc = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<title>bbw-mj report: {html.escape(log_path.name)}</title>
<style>
body {{ font-family: sans-serif; max-width: 1000px; margin: 2em auto; color: #222; }}
table {{ border-collapse: collapse; }} td {{ border: 1px solid #ccc; padding: 2px 8px; }}
figure {{ margin: 1em 0; }} img {{ max-width: 100%; }} pre {{ background: #f6f6f6; padding: 1em;
overflow-x: auto; }}
</style></head><body>
<h1>bbw-mj run report</h1>
<p>Log <code>{html.escape(str(log_path))}</code> — status <b>{html.escape(log.status)}</b>{partial_note};
scenario <b>{html.escape(spec.scenario.name)}</b>,
controller <b>{html.escape(spec.controller)}</b>,
testbed <b>{html.escape(spec.testbed.name)}</b>, feel <b>{html.escape(profile.name)}</b>.</p>
<h2>Events</h2><ul>{events}</ul>
<h2>Metrics (SI units, from the log)</h2><table>{_metrics_rows(metrics)}</table>
<h2>Plots</h2>{figs}
<h2>Provenance</h2><table>{prov}</table>
<h2>Resolved parameters (params.toml)</h2><pre>{html.escape(log.params_toml)}</pre>
<h2>Scenario (scenario.toml)</h2><pre>{html.escape(log.attachment_text('scenario.toml'))}</pre>
</body></html>
"""
    out = Path(out) if out else log_path.with_name("report.html")
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, doc)
    return out
