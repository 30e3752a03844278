"""The command line: help, summary, model export, one-line errors."""

from __future__ import annotations

import subprocess
import sys

import mujoco
import pytest

from bbw_mj.cli import main


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "bbw_mj.cli", *args],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("sub", [[], ["summary"], ["model"]])
def test_help(sub):
    r = run_cli(*sub, "--help")
    assert r.returncode == 0 and "usage: bbw-mj" in r.stdout


def test_summary(capsys):
    assert main(["summary"]) == 0
    out = capsys.readouterr().out
    assert "pedal ratio" in out and "4.141" in out


def test_model_export(tmp_path):
    out = tmp_path / "rig.xml"
    assert main(["model", "--out", str(out)]) == 0
    model = mujoco.MjModel.from_xml_path(str(out))
    assert model.joint("piston_slide").id >= 0


def test_bad_testbed_is_one_line_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("name = 'x'\n[geometry\n")
    r = run_cli("summary", "--testbed", str(bad))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "malformed TOML" in lines[0] and str(bad) in lines[0]
    r = run_cli("summary", "--testbed", "nonexistent-bed")
    assert r.returncode == 2 and "unknown testbed" in r.stderr
