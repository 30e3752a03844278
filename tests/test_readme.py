"""README's Python example runs as written (into a temporary folder)."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def python_example() -> str:
    text = README.read_text(encoding="utf-8")
    section = text[text.index("## Python"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_python_example_runs(tmp_path, monkeypatch, capsys):
    code = python_example()
    assert "runs/python-example" in code
    monkeypatch.chdir(tmp_path)
    exec(compile(code, str(README) + ":python", "exec"), {})
    assert (tmp_path / "runs/python-example/run.mcap").is_file()
    assert (tmp_path / "position.png").stat().st_size > 1000
    assert re.search(r"peak error \d+\.\d{4} mm", capsys.readouterr().out)


def test_result_as_dataframe_and_in_jupyter():
    """SimResult.to_pandas holds every channel and controller term, indexed by time,
    equal to the arrays; _repr_html_ lists every metric with its SI unit."""
    import numpy as np

    import bbw_mj
    spec = bbw_mj.RunSpec.for_setting(
        bbw_mj.load_testbed("reference"), bbw_mj.load_feel_profile("conventional"),
        bbw_mj.load_scenario("fast-apply"), duration=0.02)
    r = spec.simulate()
    df = r.to_pandas()
    assert df.index.name == "time" and np.array_equal(df.index.to_numpy(), r["time"])
    assert set(df.columns) == (set(r.channels) - {"time"}) | {f"ctl.{k}" for k in r.terms}
    for name in ("tracking_error", "p1", "valve_command"):
        assert np.array_equal(df[name].to_numpy(), r[name])
    assert r.terms and not any(c.startswith("ctl.") for c in r.to_pandas(terms=False))
    page = r._repr_html_()
    assert page.count("<tr><td>") == len(r.metrics)
    assert "<td>peak_piston_error</td>" in page and "<td>m</td>" in page
    assert f"{r.metrics['peak_piston_error_m']:.6g}" in page
    assert f"{len(r['time'])} samples" in page
