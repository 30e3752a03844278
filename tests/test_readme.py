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
    assert re.search(r"peak error \d+\.\d{4} mm", capsys.readouterr().out)
