"""MCAP logs: exact round trip, schemas, CRCs, killed / interrupted / diverged runs, memory."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from bbw_mj.errors import SimulationDiverged
from bbw_mj.feel.profile import load_feel_profile
from bbw_mj.logs.mcap import LogError, McapSink, read_log
from bbw_mj.loop.channels import CHANNELS
from bbw_mj.loop.simulate import simulate
from bbw_mj.params.scenarios import BUILTIN
from bbw_mj.runs.execute import execute
from bbw_mj.runs.spec import RunSpec, spec_from_log
from bbw_mj.controllers.feedback_linearization import FeedbackLinearizingController


def quick_spec(tb, duration=0.05, **kw):
    return RunSpec(testbed=tb, feel=load_feel_profile("conventional"),
                   scenario=BUILTIN["fast-apply"], duration=duration, **kw)


def test_round_trip_exact_schemas_and_crcs(reference_testbed, tmp_path):
    prof = load_feel_profile("conventional")
    path = tmp_path / "a.mcap"
    sink = McapSink(path, units=CHANNELS, attachments={"x.txt": ("text/plain", b"hello")},
                    metadata={"seed": "1"})
    r = simulate(reference_testbed, prof, BUILTIN["fast-apply"],
                 FeedbackLinearizingController(reference_testbed, 1e-4), duration=0.12,
                 sinks=[sink])
    log = read_log(path)
    ch = log.channels()
    for name in CHANNELS:
        assert np.array_equal(ch[name], r[name]), name        # bit for bit
    for name, arr in r.terms.items():
        assert np.array_equal(log.controller_terms[name], arr), name
    # log_time is the simulation time in ns
    np.testing.assert_array_equal(log.log_time_ns["/piston"], np.round(r["time"] * 1e9).astype(np.int64))
    assert log.attachments["x.txt"] == b"hello" and log.metadata["run"] == {"seed": "1"}
    assert log.status == "ok"
    # Every message decodes with its channel's schema through an independent decoder
    # (the MCAP project's ros2msg/CDR one, as Foxglove reads it) to the same values;
    # the JSON ones validate against their JSON schema; CRCs checked by mcap itself.
    from mcap_ros2.decoder import DecoderFactory
    factory = DecoderFactory()
    decoders, seen = {}, {}
    with open(path, "rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        assert summary.statistics.message_count == len(r["time"]) * 2 + 2  # sample, terms; 2 events
        for schema, channel, message in reader.iter_messages():
            seen[channel.topic] = (schema.encoding, channel.message_encoding)
            if channel.message_encoding == "cdr":
                if channel.id not in decoders:
                    decoders[channel.id] = factory.decoder_for("cdr", schema)
                msg = decoders[channel.id](message.data)
                k = int(round(msg.time / 1e-4))
                if channel.topic == "/sample":
                    for topic, fields in CHANNELS.groups.items():
                        group = getattr(msg, topic.strip("/"))
                        for f in fields:
                            assert getattr(group, f) == r[f][k] or (
                                np.isnan(getattr(group, f)) and np.isnan(r[f][k])), (topic, f, k)
                else:
                    for name, arr in r.terms.items():
                        assert getattr(msg, name) == arr[k], (name, k)
            else:
                jsonschema.Draft202012Validator(json.loads(schema.data)).validate(
                    json.loads(message.data))
    assert seen == {"/sample": ("ros2msg", "cdr"), "/controller": ("ros2msg", "cdr"),
                    "/events": ("jsonschema", "json")}
    # Units travel in the schema's comments.
    text = summary.schemas[next(c.schema_id for c in summary.channels.values()
                                if c.topic == "/sample")].data.decode()
    assert "float64 p1  # Pa" in text and "float64 piston_position  # m" in text


def test_chunks_cover_at_most_a_tenth_of_a_second(reference_testbed, tmp_path):
    out = execute(quick_spec(reference_testbed, duration=0.4), tmp_path, plots=False)
    with open(out.log, "rb") as fh:
        idx = make_reader(fh).get_summary().chunk_indexes
    spans = [(c.message_end_time - c.message_start_time) / 1e9 for c in idx]
    assert len(idx) >= 4 and max(spans) <= 0.1


def test_rerun_from_log_is_bit_identical(reference_testbed, tmp_path):
    from bbw_mj.params import presets
    st = presets.realistic(reference_testbed)   # noise, spool and model error: everything matters
    spec = quick_spec(st.plant, duration=0.08, controller_model=st.controller_model,
                      sensors=st.sensors,
                      controller_config={"valve_lag_compensation": True, "valve_lag": 0.0015})
    a = execute(spec, tmp_path / "a", plots=False)
    spec2 = spec_from_log(a.log)
    b = execute(spec2, tmp_path / "b", plots=False)
    la, lb = read_log(a.log), read_log(b.log)
    for topic in la.topics:
        for f in la.topics[topic]:
            assert np.array_equal(la.topics[topic][f], lb.topics[topic][f]), (topic, f)
    pa, pb = tomllib.loads(la.params_toml), tomllib.loads(lb.params_toml)
    assert pa == pb and pa["sensors"]["pot_bits"] == 12
    assert la.attachments["model.xml"] == lb.attachments["model.xml"]


def test_divergence_leaves_a_complete_log(reference_testbed, tmp_path):
    # in bounds (a force beyond 5000 N is refused before the run): a 10 bar supply that
    # cannot hold a panic stop; the rod side climbs past 10·p_S at t ≈ 0.16 s
    # with the paper's law (the adaptive one stays bounded there: 6.9 mm, no divergence)
    weak = reference_testbed.replace(**{"fluid.p_supply": 1e6})
    spec = RunSpec(testbed=weak, feel=load_feel_profile("conventional"),
                   scenario=BUILTIN["panic-stop"], duration=0.2,
                   controller="feedback-linearization")
    with pytest.raises(SimulationDiverged):
        execute(spec, tmp_path, plots=False)
    log = read_log(tmp_path / "run.mcap")      # non-stream: summary and CRCs are there
    assert log.status == "diverged"
    assert "simulation diverged at t =" in log.events[-1]["message"]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "diverged" and "diverged" in summary["message"]


def run_cli_background(args, cwd):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "bbw_mj.cli", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def wait_for_growth(path: Path, size: int, proc, timeout=120.0):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if path.exists() and path.stat().st_size > size:
            return
        if proc.poll() is not None:
            raise AssertionError(f"process ended early: {proc.stderr.read().decode()}")
        time.sleep(0.05)
    raise AssertionError("log did not grow")


def test_sigkill_leaves_a_recoverable_stream(tmp_path):
    out = tmp_path / "k"
    proc = run_cli_background(["run", "--duration", "3", "--no-plots", "--quiet", "--out", str(out)],
                              tmp_path)
    wait_for_growth(out / "run.mcap.partial", 1_500_000, proc)   # renamed run.mcap on finish
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    with pytest.raises(LogError, match="stream=True"):
        read_log(out / "run.mcap.partial")
    log = read_log(out / "run.mcap.partial", stream=True)
    t = log.topics["/piston"]["time"]
    assert len(t) > 100 and np.all(np.diff(t) > 0) and t[0] == 0.0
    # every topic recovered up to the same last finished chunk (within one chunk)
    assert abs(log.topics["/hydraulics"]["time"][-1] - t[-1]) <= 0.1


def test_sigint_finishes_the_log_with_a_diagnostic(tmp_path):
    out = tmp_path / "i"
    proc = run_cli_background(["run", "--duration", "3", "--no-plots", "--quiet", "--out", str(out)],
                              tmp_path)
    wait_for_growth(out / "run.mcap.partial", 1_500_000, proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()
    log = read_log(out / "run.mcap")
    assert log.status == "interrupted" and "interrupted by SIGINT" in log.events[-1]["message"]
    assert len(err.decode().strip().splitlines()) == 1


def peak_rss_of_run(duration, tmp_path):
    code = (
        "import resource, sys\n"
        "from bbw_mj.cli import main\n"
        f"rc = main(['run', '--duration', '{duration}', '--no-plots', '--quiet', '--physics-step',"
        " '2.5e-05', '--control-rate', '1000', '--scenario', 'sine', '--out', sys.argv[1]])\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / f"m{duration}")],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return int(r.stdout.strip().splitlines()[-1]) / 1024.0   # MiB


def test_memory_flat_in_run_length(tmp_path):
    """A 60 s simulated run (no plots) peaks within a few MiB of a 6 s one."""
    short = peak_rss_of_run(6, tmp_path)
    long = peak_rss_of_run(60, tmp_path)
    assert long - short < 8.0, (short, long)


def test_foxglove_layout_refers_to_logged_fields():
    layout = json.loads((Path(__file__).resolve().parents[1] / "docs" / "foxglove-layout.json").read_text())
    plots = [cfg for k, cfg in layout["configById"].items() if k.startswith("Plot!")]
    paths = [p["value"] for cfg in plots for p in cfg["paths"]]
    paths += [cfg["xAxisPath"]["value"] for cfg in plots if "xAxisPath" in cfg]
    assert len(paths) >= 10
    for p in paths:
        topic, group, field = p.split(".")
        assert topic == "/sample" and field in CHANNELS.groups["/" + group], p


def test_same_inputs_same_seed_bit_identical_messages(reference_testbed, tmp_path):
    """Determinism: two runs of one spec give byte-identical messages and attachments
    (only the run's own wall-clock time, in attachment create_time, may differ)."""
    from bbw_mj.params import presets
    st = presets.realistic(reference_testbed, seed=7)
    spec = quick_spec(st.plant, duration=0.03, controller_model=st.controller_model,
                      sensors=st.sensors)

    def raw(path):
        with open(path, "rb") as fh:
            r = make_reader(fh)
            msgs = [(c.topic, m.log_time, m.data) for _, c, m in r.iter_messages()]
            atts = [(a.name, a.data) for a in r.iter_attachments()]
        return msgs, atts

    a = raw(execute(spec, tmp_path / "a", plots=False).log)
    b = raw(execute(spec, tmp_path / "b", plots=False).log)
    # sample + terms per sample, 2 events; the 3D channels: the rig once, /tf and
    # /scene/state at 100 Hz (samples 0, 100, 200, 300)
    assert a == b and len(a[0]) == 2 * 301 + 2 + 1 + 2 * 4


def test_message_templates_write_what_json_dumps_writes():
    """The sink formats messages from templates; the bytes equal json.dumps's, null for NaN/inf."""
    from bbw_mj.logs.mcap import _json_number, _json_template
    rng = np.random.default_rng(3)
    keys = ("a", "b%c", "é", "x y", 'q"')
    special = [np.nan, np.inf, -np.inf, -0.0, 0.0, 5e-324, 1.7976931348623157e308, 1.0, -2.5]
    for _ in range(500):
        vals = [float(rng.choice(special)) if rng.random() < 0.3 else
                float(rng.uniform(-1, 1) * 10.0 ** rng.integers(-300, 300)) for _ in keys]
        t = float(rng.random())
        ref = json.dumps({"time": t, **{k: (v if np.isfinite(v) else None)
                                        for k, v in zip(keys, vals)}})
        assert _json_template(keys) % (_json_number(t), *map(_json_number, vals)) == ref


def test_reads_the_earlier_json_layout(tmp_path):
    """Logs of earlier versions (one JSON message per group topic, null for non-finite)
    still read into the same arrays."""
    from mcap.writer import Writer
    path = tmp_path / "old.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="bbw-mj")
        sid = w.register_schema("bbw_mj.piston", "jsonschema", b"{}")
        piston = w.register_channel("/piston", "json", sid)
        events = w.register_channel("/events", "json", sid)
        for k in range(3):
            ns = k * 100_000
            msg = {"time": k * 1e-4, "piston_position": 0.048 + k * 1e-6,
                   "tracking_error": None if k == 1 else 1e-6}
            w.add_message(piston, ns, json.dumps(msg).encode(), ns)
        w.add_message(events, 200_000, json.dumps({"time": 2e-4, "kind": "ok",
                                                    "message": "ok"}).encode(), 200_000)
        w.finish()
    log = read_log(path)
    p = log.topics["/piston"]
    np.testing.assert_array_equal(p["piston_position"], [0.048, 0.048 + 1e-6, 0.048 + 2e-6])
    assert np.isnan(p["tracking_error"][1]) and p["tracking_error"][0] == 1e-6
    assert log.status == "ok" and list(log.log_time_ns["/piston"]) == [0, 100_000, 200_000]


def test_controller_terms_of_any_names_and_changing_sets(tmp_path):
    """Names ROS does not allow go to JSON, a new set of names mid-run gets its own channel;
    read back they merge into one table in time order, NaN where a sample lacked a term."""
    path = tmp_path / "c.mcap"
    sink = McapSink(path, units=CHANNELS, attachments={}, metadata={})
    sink.start({"control_period": 1e-4, "duration": 4e-4})
    terms = [{"Kp": 1.0, "x": 2.0}, {"a": 3.0, "b": 4.0}, {"a": 5.0}, {"a": 6.0, "b": np.inf}]
    for k, t in enumerate(terms):
        values = {name: float(k) for name in CHANNELS}
        values["time"] = k * 1e-4
        sink.sample(k, values, t)
    sink.finish("ok")
    log = read_log(path)
    c = log.controller_terms
    np.testing.assert_array_equal(c["time"], [k * 1e-4 for k in range(4)])
    np.testing.assert_array_equal(c["Kp"], [1.0, np.nan, np.nan, np.nan])
    np.testing.assert_array_equal(c["a"], [np.nan, 3.0, 5.0, 6.0])
    np.testing.assert_array_equal(c["b"], [np.nan, 4.0, np.nan, np.inf])
    np.testing.assert_array_equal(log.topics["/piston"]["piston_position"], [0.0, 1.0, 2.0, 3.0])
    with open(path, "rb") as fh:
        encodings = sorted(ch.message_encoding for ch in make_reader(fh).get_summary()
                           .channels.values() if ch.topic == "/controller")
    assert encodings == ["cdr", "cdr", "json"]


#: Field types Foxglove's JSON-schema parser maps (one type name per field; every version
#: requires "type": "object" and reads the fields from "properties").
FOXGLOVE_JSON_FIELD_TYPES = {"boolean", "string", "number", "integer", "object", "array"}


def test_json_controller_terms_have_a_schema_foxglove_reads(tmp_path):
    """The JSON fallback's schema names every field of its messages in ``properties``
    with a single type; its finite messages validate against it."""
    path = tmp_path / "j.mcap"
    sink = McapSink(path, units=CHANNELS, attachments={}, metadata={})
    sink.start({"control_period": 1e-4, "duration": 3e-4})
    for k in range(3):
        values = {name: float(k) for name in CHANNELS}
        values["time"] = k * 1e-4
        sink.sample(k, values, {"Kp": 1.5 * k, "x y": -2.0})
    sink.finish("ok")
    with open(path, "rb") as fh:
        for schema, channel, message in make_reader(fh, validate_crcs=True).iter_messages(
                topics=["/controller"]):
            definition = json.loads(schema.data)
            assert schema.encoding == "jsonschema" and definition["type"] == "object"
            body = json.loads(message.data)
            assert set(definition["properties"]) == set(body) == {"time", "Kp", "x y"}
            assert all(f["type"] in FOXGLOVE_JSON_FIELD_TYPES
                       for f in definition["properties"].values())
            jsonschema.Draft202012Validator(definition).validate(body)


@pytest.mark.parametrize("schema, data, words", [
    (b"string data", b"\x00\x01\x00\x00" + b"\x03\x00\x00\x00ab\x00", "field type 'string'"),
    (b"float64 time\nfloat64 x", b"\x00\x01\x00\x00" + bytes(8), "does not match its schema"),
    (b"float64", b"\x00\x01\x00\x00" + bytes(8), "not 'TYPE NAME'"),
])
def test_a_foreign_cdr_channel_is_a_clean_error(tmp_path, schema, data, words):
    from mcap.writer import Writer
    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="other")
        cid = w.register_channel("/chatter", "cdr", w.register_schema("x/Msg", "ros2msg", schema))
        w.add_message(cid, 0, data, 0)
        w.finish()
    with pytest.raises(LogError, match=words) as info:
        read_log(path)
    assert "/chatter" in str(info.value) and str(path) in str(info.value)
