"""Names, parameter files and logs as untrusted input (docs/reliability.md).

A word is always the built-in; parameter files must be regular files under a size
limit; names that become paths stay one safe component; a damaged, hand-edited,
truncated or empty log gives one line and exit code 2 from every command that reads
it (or the same result as the intact log), never a traceback.
"""

from __future__ import annotations

import contextlib
import io
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import tomli_w
from hypothesis import given, settings
from hypothesis import strategies as st

from bbw_mj.cli.main import main
from bbw_mj.errors import ParameterError
from bbw_mj.feel.fit import read_feel_csv
from bbw_mj.feel.profile import load_feel_profile
from bbw_mj.logs.mcap import LogError, McapSink, read_log
from bbw_mj.loop.channels import CHANNELS
from bbw_mj.params.fields import safe_name, slug
from bbw_mj.params.files import MAX_CSV_BYTES, MAX_TOML_BYTES
from bbw_mj.params.scenarios import BUILTIN, Scenario, load_scenario
from bbw_mj.params.testbed import load_testbed, models_dir
from bbw_mj.runs.spec import spec_from_log
from bbw_mj.studies.sweep.definition import load_sweep


def cli(*argv) -> tuple[int, str, str]:
    """``bbw-mj ARGV`` in this process: (exit code, stdout, stderr); a traceback fails the test."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main([str(a) for a in argv])
    return rc, out.getvalue(), err.getvalue()


def one_line_error(result, *words) -> str:
    rc, _, err = result
    assert rc == 2, result
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


# ------------------------------------------------------------------------ names and files

def test_a_word_is_always_the_builtin(tmp_path, monkeypatch):
    """Files and folders named like built-ins in the working directory do not shadow them."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "reference").mkdir()
    (tmp_path / "conventional").write_text("not = [toml")
    (tmp_path / "fast-apply").write_text("time_s,force_N\n0,1\n1,2\n")
    builtin = models_dir() / "testbeds" / "reference.toml"
    assert load_testbed("reference") == load_testbed(builtin)
    assert load_feel_profile("conventional").name == "conventional"
    assert load_scenario("fast-apply") is BUILTIN["fast-apply"]
    rc, out, _ = cli("summary", "--testbed", "reference")
    assert rc == 0 and f"testbed file: {builtin}" in out
    # with a path separator it is the path
    one_line_error(cli("summary", "--testbed", "./reference"), "reference", "is a directory")
    with pytest.raises(ParameterError, match="malformed TOML"):
        load_feel_profile(Path("conventional"))          # a Path is always a path


@pytest.mark.parametrize("load, kind, known", [
    (load_testbed, "testbed", "reference"), (load_feel_profile, "feel profile", "conventional"),
    (load_scenario, "scenario", "fast-apply")])
def test_an_unknown_word_lists_the_builtins(load, kind, known):
    with pytest.raises(ParameterError) as info:
        load("no-such-thing")
    msg = str(info.value)
    assert f"unknown {kind}" in msg and known in msg and "\n" not in msg


def _special(tmp_path: Path, what: str, suffix: str) -> Path:
    path = tmp_path / f"input{suffix}"
    if what == "directory":
        path.mkdir()
    elif what == "FIFO":
        os.mkfifo(path)
    elif what == "device":
        path.symlink_to("/dev/zero")
    else:                                        # a sparse file one byte over the limit
        with open(path, "wb") as fh:
            fh.truncate((MAX_CSV_BYTES if suffix == ".csv" else MAX_TOML_BYTES) + 1)
    return path


LOADERS = [(load_testbed, ".toml"), (load_feel_profile, ".toml"), (load_scenario, ".toml"),
           (load_scenario, ".csv"), (load_sweep, ".toml"), (read_feel_csv, ".csv")]
REASONS = {"directory": "is a directory", "FIFO": "is a FIFO", "device": "is a device",
           "oversize": "larger than"}


@pytest.mark.parametrize("what", list(REASONS))
@pytest.mark.parametrize("load, suffix", LOADERS,
                         ids=[f"{f.__name__}{s}" for f, s in LOADERS])
def test_every_loader_refuses_what_is_not_a_small_regular_file(tmp_path, load, suffix, what):
    path = _special(tmp_path, what, suffix)
    with pytest.raises(ParameterError) as info:
        load(str(path))
    msg = str(info.value)
    assert str(path) in msg and REASONS[what] in msg and "\n" not in msg


def test_dev_zero_as_testbed_is_refused_at_once():
    r = subprocess.run([sys.executable, "-m", "bbw_mj.cli", "summary", "--testbed", "/dev/zero"],
                       capture_output=True, text=True, timeout=120)
    one_line_error((r.returncode, r.stdout, r.stderr), "/dev/zero", "is a device")


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=120))
def test_safe_name_never_leaves_the_folder(text):
    root = Path("/nonexistent-root/out")
    try:
        name = safe_name(text, "name")
    except ParameterError as err:
        assert "not usable as a file name" in str(err)
        return
    assert name == text and 1 <= len(name) <= 100 and not name.startswith(".")
    assert Path(os.path.normpath(root / name)).parent == root
    assert "/" not in name and "\\" not in name and "\x00" not in name


@settings(max_examples=200, deadline=None)
@given(st.text(min_size=1, max_size=200))
def test_slug_of_any_name_is_a_safe_name(text):
    assert safe_name(slug(text), "name") == slug(text)


@pytest.mark.parametrize("bad", ["", ".", "..", "../x", "a/b", "a\\b", ".hidden", "x" * 101,
                                 "a\x00b", "/abs", "C:x", "a b"])
def test_safe_name_refuses(bad):
    with pytest.raises(ParameterError, match="not usable as a file name"):
        safe_name(bad, "name")


SWEEP = """name = {name!r}
model = "quasi-static"
[[fields]]
path = "geometry.r1"
low = 0.06
high = 0.08
points = 2
"""


@pytest.mark.parametrize("name", ["../../outside", "/tmp/abs", "a/b", ".."])
def test_a_sweep_name_with_path_components_is_refused(tmp_path, name):
    work = tmp_path / "work"
    work.mkdir()
    path = work / "s.toml"
    path.write_text(SWEEP.format(name=name))
    with pytest.raises(ParameterError) as info:
        load_sweep(path)
    assert "field 'name'" in str(info.value) and str(path) in str(info.value)
    before = sorted(tmp_path.rglob("*"))
    line = one_line_error(cli("sweep", path, "--workers", "0", "--no-plots"), "name")
    assert str(path) in line and sorted(tmp_path.rglob("*")) == before


def test_a_safe_sweep_name_and_a_stem_name_load(tmp_path):
    path = tmp_path / "my sweep.toml"
    path.write_text(SWEEP.format(name="r1-study_2"))
    assert load_sweep(path).name == "r1-study_2"
    path.write_text(SWEEP.split("\n", 1)[1])                  # no name: the file's stem
    assert load_sweep(path).name == "my_sweep"


def test_compare_refuses_scenarios_whose_file_names_collide(tmp_path):
    from bbw_mj.studies.compare import compare_testbeds
    tb = load_testbed("reference")
    a = Scenario("a b", 0.1, "ramps", (0.0, 0.1), (0.0, 10.0))
    b = Scenario("a_b", 0.1, "ramps", (0.0, 0.1), (0.0, 10.0))
    with pytest.raises(ParameterError, match="distinct as file names"):
        compare_testbeds([tb, tb], [a, b], load_feel_profile("conventional"), tmp_path / "c",
                         simulate=False)
    assert not (tmp_path / "c").exists()


# ------------------------------------------------------------------------------ logs

@pytest.fixture(scope="module")
def clean_log(tmp_path_factory) -> Path:
    """One small real log (0.05 s) for the whole module."""
    out = tmp_path_factory.mktemp("clean") / "run"
    rc, _, err = cli("run", "--duration", "0.05", "--no-plots", "--quiet", "--out", out)
    assert rc == 0, err
    return out / "run.mcap"


def _copy(src: Path, data: bytes, folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "run.mcap"
    path.write_bytes(data)
    return path


READERS = (("inspect",), ("inspect", "--params"), ("export", "--csv", "{dir}/x.csv"))


def _outputs(path: Path) -> list[tuple[int, str, str]]:
    """What the reading commands print for ``path`` (its folder written as DIR), and the
    exported CSV."""
    res = []
    for cmd in READERS:
        argv = [a.format(dir=path.parent) for a in cmd]
        rc, out, err = cli(argv[0], path, *argv[1:])
        res.append((rc, out.replace(str(path.parent), "DIR"), err))
    csv = path.parent / "x.csv"
    res.append(csv.read_text().replace(str(path.parent), "DIR") if csv.exists() else None)
    return res


@pytest.fixture(scope="module")
def clean_outputs(clean_log, tmp_path_factory):
    return _outputs(_copy(clean_log, clean_log.read_bytes(), tmp_path_factory.mktemp("c")))


@settings(max_examples=40, deadline=None)
@given(data=st.data())
def test_a_flipped_byte_anywhere_is_one_line_or_changes_nothing(clean_log, clean_outputs,
                                                                tmp_path_factory, data):
    raw = clean_log.read_bytes()
    pos = data.draw(st.integers(0, len(raw) - 1), label="offset")
    bad = bytearray(raw)
    bad[pos] ^= data.draw(st.integers(1, 255), label="xor")
    path = _copy(clean_log, bytes(bad), tmp_path_factory.mktemp("flip"))
    got = _outputs(path)
    for result, want in zip(got[:-1], clean_outputs[:-1]):
        if result[0] != 0:
            one_line_error(result, str(path))
        else:
            assert result == want
    if got[2][0] == 0:
        assert got[-1] == clean_outputs[-1]          # the exported CSV, byte for byte
    try:
        spec = spec_from_log(path)
    except (LogError, ParameterError) as err:
        assert "\n" not in str(err) and str(path) in str(err)
    else:
        assert spec.testbed == spec_from_log(clean_log).testbed


def _attachment_span(raw: bytes, data: bytes) -> tuple[int, int]:
    start = raw.find(data)
    assert start > 0 and raw.find(data, start + 1) < 0
    return start, start + len(data)


@settings(max_examples=25, deadline=None)
@given(data=st.data())
def test_a_corrupted_params_attachment_is_named_by_every_reader(clean_log, tmp_path_factory,
                                                                data):
    """CRCs of attachments are checked: inspect, export, plot, report, run --from and
    spec_from_log all refuse a damaged params.toml in one line naming it."""
    raw = clean_log.read_bytes()
    lo, hi = _attachment_span(raw, read_log(clean_log).attachments["params.toml"])
    pos = data.draw(st.integers(lo, hi - 1), label="offset")
    bad = bytearray(raw)
    bad[pos] ^= data.draw(st.integers(1, 255), label="xor")
    folder = tmp_path_factory.mktemp("att")
    path = _copy(clean_log, bytes(bad), folder)
    for argv in (("inspect", path), ("inspect", "--stream", path),
                 ("export", path, "--csv", folder / "x.csv"),
                 ("plot", path, "--out", folder / "p"), ("report", path),
                 ("run", "--from", path, "--out", folder / "again", "--quiet", "--no-plots")):
        one_line_error(cli(*argv), f"{path}:params.toml", "CRC")
    assert not (folder / "x.csv").exists() and not (folder / "again").exists()
    with pytest.raises(LogError, match="params.toml: attachment CRC mismatch"):
        spec_from_log(path)


def _log_with(path: Path, clean_log: Path, **attachments) -> Path:
    """A log stopped before its first sample, with the clean log's attachments and metadata
    except those given (bytes; None drops one): a hand-edited log with valid CRCs."""
    clean = read_log(clean_log)
    atts = {name: ("application/toml" if name.endswith(".toml") else "application/xml", data)
            for name, data in clean.attachments.items()}
    for name, data in attachments.items():
        name = name.replace("_", ".")
        if data is None:
            atts.pop(name)
        else:
            atts[name] = ("application/toml", data)
    sink = McapSink(path, units=CHANNELS, attachments=atts, metadata=clean.metadata["run"])
    sink.start({"control_period": 1e-4, "duration": 0.05})
    sink.finish("interrupted", "interrupted at t = 0 s")
    return path


def _edited(clean_log, change) -> bytes:
    params = tomllib.loads(read_log(clean_log).params_toml)
    change(params)
    return tomli_w.dumps(params).encode()


def _set(table_path: str, value):
    def change(params):
        *head, last = table_path.split(".")
        t = params
        for h in head:
            t = t[h]
        if value is KeyError:
            del t[last]
        else:
            t[last] = value
    return change


EDITS = [
    ("params_toml", b"run = [not toml", "malformed TOML"),
    ("params_toml", b"\xff\xfe\x00", "not UTF-8"),
    ("params_toml", None, "no params.toml attachment"),
    ("scenario_toml", None, "no scenario.toml attachment"),
    ("scenario_toml", b"name = 'x'\nduration = -1.0\ntimes = [0.0, 1.0]\nforces = [0.0, 1.0]\n",
     "run.mcap:scenario.toml: field 'duration'"),
    ("params_toml", _set("testbed.geometry.r1", -0.07), "field 'testbed.geometry.r1'"),
    ("params_toml", _set("run", KeyError), "field 'run'"),
    ("params_toml", _set("run.control_period", "fast"), "field 'run.control_period'"),
    ("params_toml", _set("run.controller", "../../x"), "field 'run.controller'"),
    ("params_toml", _set("controller_config.pole_1", "x"), "field 'controller_config.pole_1'"),
    ("params_toml", _set("controller_config.no_such_option", 1.0),
     "field 'controller_config.no_such_option'"),
    ("params_toml", _set("feel.s_max", [1, 2]), "field 'feel.s_max'"),
    ("params_toml", _set("sensors.seed", -1), "field 'sensors.seed'"),
    ("params_toml", _set("extra", {"a": 1}), "field 'extra'"),
]


@pytest.mark.parametrize("name, edit, words", EDITS, ids=[w for _, _, w in EDITS])
def test_a_hand_edited_attachment_is_one_line_naming_log_and_attachment(
        clean_log, tmp_path, name, edit, words):
    data = _edited(clean_log, edit) if callable(edit) else edit
    path = _log_with(tmp_path / "run.mcap", clean_log, **{name: data})
    attachment = name.replace("_", ".")
    for argv in (("plot", path, "--out", tmp_path / "p"), ("report", path),
                 ("run", "--from", path, "--out", tmp_path / "again", "--quiet", "--no-plots")):
        line = one_line_error(cli(*argv), words)
        assert f"{path}:{attachment}" in line or f"{path}: no {attachment}" in line, line
    with pytest.raises((LogError, ParameterError), match=words.replace("[", "\\[")):
        spec_from_log(path)
    assert cli("inspect", path)[0] == 0            # inspect does not need the parameters


def test_a_log_stopped_before_its_first_sample(clean_log, tmp_path):
    """inspect says 0 samples, export writes the header alone, plot and report refuse in
    one line, the run specification still reads."""
    path = _log_with(tmp_path / "run.mcap", clean_log)
    rc, out, _ = cli("inspect", path)
    assert rc == 0 and "status: interrupted  samples: 0" in out
    rc, out, _ = cli("export", path, "--csv", tmp_path / "x.csv")
    assert rc == 0 and "(0 rows)" in out
    lines = (tmp_path / "x.csv").read_text().splitlines()
    assert len(lines) == 2 and lines[0].startswith("# bbw-mj export") \
        and lines[1].startswith("time,pedal_force,")
    for argv in (("plot", path, "--out", tmp_path / "p"), ("report", path)):
        one_line_error(cli(*argv), str(path), "0 samples")
    spec, clean = spec_from_log(path), spec_from_log(clean_log)
    assert (spec.testbed, spec.controller, spec.duration) == \
        (clean.testbed, clean.controller, clean.duration)


def test_a_log_cut_before_its_first_chunk(clean_log, tmp_path):
    """A killed run whose file ends before the first chunk: 0 samples with --stream,
    a one-line error naming --stream without."""
    raw = clean_log.read_bytes()
    pos = 8
    while raw[pos] != 0x06:                      # the first Chunk record
        pos += 9 + int.from_bytes(raw[pos + 1:pos + 9], "little")
    path = _copy(clean_log, raw[:pos], tmp_path)
    rc, out, _ = cli("inspect", "--stream", path)
    assert rc == 0 and "status: unfinished  samples: 0" in out and "params.toml" in out
    rc, out, _ = cli("export", "--stream", path, "--csv", tmp_path / "x.csv")
    assert rc == 0 and "(0 rows)" in out
    one_line_error(cli("inspect", path), str(path), "stream=True")


def test_a_damaged_summary_json_beside_a_log_is_one_line(clean_log, tmp_path):
    """inspect shows the log (the record) and one line on the summary beside it."""
    path = _copy(clean_log, clean_log.read_bytes(), tmp_path)
    (tmp_path / "summary.json").write_text('{"metrics": {"peak": "high"}}')
    rc, out, err = cli("inspect", path)
    assert rc == 0 and "metric peak = high" in out and "Traceback" not in err
    for damaged in ("{", "[1, 2]"):
        (tmp_path / "summary.json").write_text(damaged)
        rc, out, err = cli("inspect", path)
        notes = [line for line in out.splitlines() if "summary:" in line]
        assert rc == 0 and "samples:" in out and not err.strip(), (out, err)
        assert len(notes) == 1 and "summary.json" in notes[0] and "metrics not shown" in notes[0]
    (tmp_path / "summary.json").unlink()
    os.mkfifo(tmp_path / "summary.json")          # never blocks on a FIFO
    rc, out, _ = cli("inspect", path)
    assert rc == 0 and "FIFO" in out


@pytest.mark.parametrize("controller", ["pid", "feedback-linearization"])
def test_the_checked_attachments_of_every_controller_read_back(tmp_path, controller):
    """The stricter reading of params.toml accepts what every closed-loop controller's run
    writes (the options checked against its configuration dataclass)."""
    from bbw_mj.runs.spec import RunSpec
    spec = RunSpec.for_setting(load_testbed("reference"), load_feel_profile("conventional"),
                               BUILTIN["fast-apply"], controller=controller,
                               setting="realistic", duration=0.05)
    params, scenario = spec.to_tables()
    path = tmp_path / "run.mcap"
    sink = McapSink(path, units=CHANNELS, metadata={}, attachments={
        "params.toml": ("application/toml", tomli_w.dumps(params).encode()),
        "scenario.toml": ("application/toml", tomli_w.dumps(scenario).encode())})
    sink.start({"control_period": 1e-4, "duration": 0.05})
    sink.finish("interrupted")
    back = spec_from_log(path)
    assert back.to_tables() == (params, scenario)
    assert (back.testbed, back.controller_model, back.sensors, back.controller) == \
        (spec.testbed, spec.controller_model, spec.sensors, spec.controller)
