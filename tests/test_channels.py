"""A channel is declared once (bbw_mj/loop/channels.py): everything else follows from it.

The table gives each channel's name, unit, log group and value; CHANNELS, the row's
record dtype, the compiled row writer and the MCAP schema derive from it.  The test
that counts: a copy of the package with one line added to that one file records the
new channel in a result, in the log's schema and messages, in both loops.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from bbw_mj.logs.mcap import sample_groups, sample_schema, schema_fields
from bbw_mj.loop.channels import CHANNEL_TABLE, CHANNELS, COLUMN, ROW
from bbw_mj.loop.compiled import LOOP_PARAMS, SAMPLE

ROOT = Path(__file__).resolve().parents[1]


def test_everything_derives_from_the_table():
    assert list(CHANNELS) == [name for name, *_ in CHANNEL_TABLE] == list(ROW.names)
    assert dict(CHANNELS) == {name: unit for name, unit, _, _ in CHANNEL_TABLE}
    assert all(ROW[name] == np.float64 for name in ROW.names) and ROW.itemsize == 8 * len(ROW)
    assert COLUMN == {name: i for i, name in enumerate(CHANNELS)}
    grouped = [name for names in CHANNELS.groups.values() for name in names]
    assert sorted(grouped + ["time"]) == sorted(CHANNELS)
    fields = schema_fields(sample_schema(CHANNELS))
    assert fields[0] == (None, "time")
    assert [f for _, f in fields[1:]] == grouped
    assert {("/" + g if g else None) for g, _ in fields[1:]} == set(CHANNELS.groups)


def test_each_value_names_quantities_the_sample_has():
    for name, _, _, value in CHANNEL_TABLE:
        words = (value or f"q.{name}").replace("(", " ").replace(")", " ").split()
        for w in words:
            if w.startswith("q."):
                assert w[2:] in SAMPLE.names, (name, w)
            elif w.startswith("c."):
                assert w[2:] in LOOP_PARAMS.names, (name, w)


def test_a_plain_mapping_gets_one_group():
    assert sample_groups({"time": "s", "a": "m"}) == {"/channels": ("a",)}


_RUN = r"""
import sys, tempfile
from pathlib import Path
import numpy as np
from bbw_mj import load_testbed, load_feel_profile
from bbw_mj.controllers.open_loop import OpenLoopValve, StepProgram
from bbw_mj.logs.mcap import McapSink, read_log
from bbw_mj.loop.channels import CHANNELS
from bbw_mj.loop.simulate import simulate
from bbw_mj.params.scenarios import BUILTIN
import bbw_mj
assert bbw_mj.__file__.startswith(sys.argv[1]), bbw_mj.__file__
tb = load_testbed("reference")
results = []
for compiled in (False, True):
    path = Path(tempfile.mkdtemp()) / "run.mcap"
    sink = McapSink(path, units=CHANNELS, attachments={}, metadata={})
    ctl = OpenLoopValve(1e-4, StepProgram(((0.0, 0.0), (0.004, 0.2))))
    r = simulate(tb, load_feel_profile("conventional"), BUILTIN["fast-apply"], ctl,
                 duration=0.01, sinks=[sink], compiled=compiled)
    assert r.info["compiled"] is compiled
    log = read_log(path)
    x = r["pressure_difference"]
    assert np.array_equal(x, r["p1"] - r["p2"]) and np.ptp(x) > 0
    assert np.array_equal(log.topics["/hydraulics"]["pressure_difference"], x)
    schema = path.read_bytes()
    assert b"float64 pressure_difference  # Pa" in schema
    results.append(x)
assert np.array_equal(results[0], results[1])
print("ok")
"""


def test_a_channel_is_added_by_one_line_in_one_file(tmp_path):
    """Copy the package (installed layout), add a channel to the table, run both loops."""
    pkg = tmp_path / "site" / "bbw_mj"
    skip = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(ROOT / "bbw_mj", pkg, ignore=skip)
    shutil.copytree(ROOT / "controllers", pkg / "controllers", ignore=skip)
    shutil.copytree(ROOT / "models", pkg / "models", ignore=skip)
    table = pkg / "loop" / "channels.py"
    text = table.read_text(encoding="utf-8")
    anchor = '    ("feel_phase", "1", "/feel", None),'
    assert text.count(anchor) == 1
    line = '    ("pressure_difference", "Pa", "/hydraulics", "q.p1 - q.p2"),'
    table.write_text(text.replace(anchor, anchor + "\n" + line), encoding="utf-8")
    env = {k: v for k, v in os.environ.items() if k != "BBW_MJ_MODELS"}
    env["PYTHONPATH"] = str(pkg.parent)
    env["NUMBA_CACHE_DIR"] = str(tmp_path / "numba")      # a cold compile of the copy
    out = subprocess.run([sys.executable, "-c", _RUN, str(pkg)], capture_output=True,
                         text=True, cwd=tmp_path, env=env, timeout=900, check=False)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-3000:]
