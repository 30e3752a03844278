"""MCAP logs of runs: a streaming writer (a loop sink) and a reader into numpy arrays.

Layout (docs/logs.md):

* one JSON message per topic per control sample, log_time = publish_time =
  simulation time in ns; topics group the loop's channels by meaning
  (``TOPICS``) and every message also carries ``time`` (s);
* ``/controller``: the controller's named internal terms;
* ``/events``: run start, MuJoCo warnings and the final status with its
  diagnostic message (``ok``, ``diverged``, ``interrupted``, ``error``);
* schemas: JSON Schema (``jsonschema`` encoding) with the unit of each field,
  so Foxglove plots every field;
* attachments: ``model.xml`` (compiled MJCF of the run), ``params.toml``
  (the complete resolved parameter set), ``scenario.toml``;
* metadata ``run``: bbw-mj, mujoco, numpy, Python versions, git commit, seed,
  command line;
* zstd chunks of about 0.05 s of simulated time, so a killed run loses little;
  the file is finished (summary, CRCs) on every normal end, on Ctrl-C and on an
  error such as a divergence.

Non-finite numbers are written as JSON ``null`` (JSON has no NaN) and read back as NaN.
"""

from __future__ import annotations

import json
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import BbwError

#: Topic → channels of ``bbw_mj.sim.CHANNELS`` it carries.
TOPICS = {
    "/driver": ("driver_force", "pad_force", "pad_force_measured"),
    "/pedal": ("pedal_angle", "pedal_angle_measured", "pedal_travel"),
    "/feel": ("travel_feel", "travel_feel_velocity", "travel_ref", "travel_ref_velocity",
              "travel_ref_acceleration", "travel_ref_jerk", "feel_phase"),
    "/piston": ("piston_position_ref", "piston_velocity_ref", "piston_acceleration_ref",
                "piston_jerk_ref", "piston_position", "piston_velocity", "tracking_error"),
    "/hydraulics": ("p1", "p2", "p1_measured", "p2_measured", "flow_1", "flow_2",
                    "piston_force", "seal_friction"),
    "/valve": ("valve_command", "valve_command_unsaturated", "valve_opening"),
    "/diagnostics": ("loop_gap",),
}
SIM_TIME_PER_CHUNK = 0.05  # s of simulated time per zstd chunk (a kill loses at most this)


class LogError(BbwError):
    """A file is not a readable bbw-mj MCAP log."""


def _json_number(x: float) -> str:
    """``x`` as json.dumps writes a float, non-finite as null (x - x is 0 only if finite)."""
    return float.__repr__(x) if x - x == 0.0 else "null"


def _json_template(keys) -> str:
    """``'{"time": %s, "k1": %s, ...}'``: the layout json.dumps gives the same keys."""
    keys = (json.dumps(k).replace("%", "%%") for k in ("time", *keys))
    return "{" + ", ".join(f"{k}: %s" for k in keys) + "}"


def _schema(topic: str, fields, units: dict) -> bytes:
    props = {"time": {"type": "number", "description": "simulation time, s"}}
    for f in fields:
        props[f] = {"type": ["number", "null"], "description": units.get(f, "")}
    return json.dumps({"title": f"bbw_mj{topic.replace('/', '.')}", "type": "object",
                       "properties": props, "required": ["time", *fields]}).encode()


def git_commit(repo: Path | None = None) -> str:
    """The checkout's commit (with '+dirty' if modified), or '' when unknown."""
    repo = repo or Path(__file__).resolve().parents[1]
    try:
        sha = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True,
                             text=True, timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(repo), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return sha + ("+dirty" if sha and dirty else "")
    except (OSError, subprocess.SubprocessError):
        return ""


def provenance(seed: int | None = None, argv=None) -> dict[str, str]:
    """Versions, commit, seed and command line, as MCAP metadata (strings)."""
    import mujoco
    from . import __version__
    return {"bbw_mj": __version__, "mujoco": mujoco.__version__, "numpy": np.__version__,
            "python": platform.python_version(), "git_commit": git_commit(),
            "seed": "" if seed is None else str(seed),
            "command_line": " ".join(sys.argv if argv is None else argv)}


class McapSink:
    """Streams a run into an MCAP file (a :class:`bbw_mj.sim.Sink`)."""

    def __init__(self, path: str | Path, *, units: dict, attachments: dict[str, tuple[str, bytes]],
                 metadata: dict[str, str]):
        self.path = Path(path)
        self.units = units
        self.attachments = attachments
        self.metadata = metadata
        self._writer = None
        self._file = None
        self._warned: dict[str, int] = {}

    def start(self, info: dict) -> None:
        from mcap.writer import CompressionType, Writer
        per_sample = 40 * sum(len(v) + 1 for v in TOPICS.values()) + 600  # bytes, JSON estimate
        chunk = int(max(32 * 1024, SIM_TIME_PER_CHUNK / info["control_period"] * per_sample))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        w = self._writer = Writer(self._file, chunk_size=chunk, compression=CompressionType.ZSTD,
                                  enable_crcs=True, enable_data_crcs=True)
        w.start(profile="", library="bbw-mj")
        self._channels = {}
        for topic, fields in TOPICS.items():
            sid = w.register_schema(f"bbw_mj{topic.replace('/', '.')}", "jsonschema",
                                    _schema(topic, fields, self.units))
            self._channels[topic] = (w.register_channel(topic, "json", sid), fields)
        self._templates = [(cid, _json_template(fields), fields)
                           for cid, fields in self._channels.values()]
        self._ctrl_templates = {}
        sid = w.register_schema("bbw_mj.controller", "jsonschema", json.dumps(
            {"title": "bbw_mj.controller", "type": "object",
             "description": "controller internals, SI units; fields depend on the controller",
             "additionalProperties": {"type": ["number", "null"]}}).encode())
        self._ctrl_channel = w.register_channel("/controller", "json", sid)
        sid = w.register_schema("bbw_mj.event", "jsonschema", json.dumps(
            {"title": "bbw_mj.event", "type": "object",
             "properties": {"time": {"type": "number"}, "kind": {"type": "string"},
                            "message": {"type": "string"}}}).encode())
        self._event_channel = w.register_channel("/events", "json", sid)
        now = time.time_ns()
        for name, (media, data) in self.attachments.items():
            w.add_attachment(create_time=now, log_time=0, name=name, media_type=media, data=data)
        w.add_metadata("run", dict(self.metadata))
        w.add_metadata("info", {k: str(v) for k, v in info.items()})
        self._event(0.0, "start", f"run of {info.get('duration', 0):g} s started")
        self._last_time = 0.0

    def _event(self, t: float, kind: str, message: str) -> None:
        ns = int(round(t * 1e9))
        self._writer.add_message(self._event_channel, ns, json.dumps(
            {"time": t, "kind": kind, "message": message}).encode(), ns)

    def sample(self, index: int, values: dict, terms: dict) -> None:
        t = values["time"]
        ns = int(round(t * 1e9))
        add = self._writer.add_message
        num = _json_number
        tt = num(t)
        # Messages are formatted from per-topic templates: the bytes json.dumps
        # would write (tests/test_mcap_log.py), at a fraction of its cost.
        for cid, template, fields in self._templates:
            msg = template % (tt, *[num(values[f]) for f in fields])
            add(cid, ns, msg.encode(), ns)
        keys = tuple(terms)
        template = self._ctrl_templates.get(keys)
        if template is None:
            template = self._ctrl_templates[keys] = _json_template(keys)
        msg = template % (tt, *[num(float(v)) for v in terms.values()])
        add(self._ctrl_channel, ns, msg.encode(), ns)
        self._last_time = t

    def warning(self, t: float, text: str) -> None:
        """Record a MuJoCo (or other) warning as an event."""
        if self._writer is not None:
            self._event(t, "warning", text)

    def finish(self, status: str, message: str = "") -> None:
        if self._writer is None:
            return
        try:
            self._event(self._last_time, status, message or status)
            self._writer.finish()
        finally:
            self._file.close()
            self._writer = None


# -- reading ---------------------------------------------------------------------

@dataclass
class LogData:
    """A log read back: arrays by topic and field, plus attachments and metadata."""

    path: Path
    topics: dict[str, dict[str, np.ndarray]]
    log_time_ns: dict[str, np.ndarray]
    attachments: dict[str, bytes]
    metadata: dict[str, dict[str, str]]
    events: list[dict] = field(default_factory=list)

    def channels(self) -> dict[str, np.ndarray]:
        """The loop's channels by name (as in ``SimResult.channels``)."""
        out = {}
        for topic, fields in self.topics.items():
            if topic == "/controller":
                continue
            for name, arr in fields.items():
                out[name] = arr
        return out

    @property
    def controller_terms(self) -> dict[str, np.ndarray]:
        return self.topics.get("/controller", {})

    @property
    def status(self) -> str:
        ends = [e for e in self.events if e["kind"] not in ("start", "warning")]
        return ends[-1]["kind"] if ends else "unfinished"

    @property
    def params_toml(self) -> str:
        return self.attachments.get("params.toml", b"").decode()

    def to_pandas(self):
        """One DataFrame of all channels, indexed by time (needs pandas)."""
        import pandas as pd
        return pd.DataFrame(self.channels()).set_index("time")


def _messages(path: Path, stream: bool):
    from mcap.reader import make_reader
    from mcap.stream_reader import StreamReader
    from mcap.records import Channel, Message
    f = open(path, "rb")
    try:
        if not stream:
            reader = make_reader(f, validate_crcs=True)
            for _schema, channel, message in reader.iter_messages():
                yield "message", channel.topic, message
            for att in reader.iter_attachments():
                yield "attachment", att.name, att.data
            for md in reader.iter_metadata():
                yield "metadata", md.name, md.metadata
            return
        channels = {}
        from mcap.records import Attachment, Metadata
        for record in StreamReader(f, skip_magic=False, emit_chunks=False, validate_crcs=True).records:
            if isinstance(record, Channel):
                channels[record.id] = record.topic
            elif isinstance(record, Message):
                yield "message", channels[record.channel_id], record
            elif isinstance(record, Attachment):
                yield "attachment", record.name, record.data
            elif isinstance(record, Metadata):
                yield "metadata", record.name, record.metadata
    finally:
        f.close()


def read_log(path: str | Path, *, stream: bool = False) -> LogData:
    """Read a log into arrays. ``stream=True`` reads a truncated file (a killed run)
    record by record up to its last complete chunk."""
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such file")
    with open(path, "rb") as fh:
        if fh.read(8) != b"\x89MCAP0\r\n":
            raise LogError(f"{path}: not an MCAP file (bad magic)")
    rows: dict[str, list] = {}
    times: dict[str, list] = {}
    attachments, metadata = {}, {}
    events = []
    try:
        for kind, name, payload in _messages(path, stream):
            if kind == "message":
                msg = json.loads(payload.data)
                if name == "/events":
                    events.append(msg)
                    continue
                rows.setdefault(name, []).append(msg)
                times.setdefault(name, []).append(payload.log_time)
            elif kind == "attachment":
                attachments[name] = bytes(payload)
            else:
                metadata[name] = dict(payload)
    except LogError:
        raise
    except Exception as err:  # truncated or corrupt file: keep what was read in stream mode
        if not stream:
            raise LogError(f"{path}: unreadable MCAP ({type(err).__name__}: {err}); "
                           "a killed run can be read with stream=True") from None
    topics = {}
    for topic, msgs in rows.items():
        keys = list(msgs[0].keys())
        topics[topic] = {k: np.array([np.nan if m.get(k) is None else m[k] for m in msgs],
                                     dtype=float) for k in keys}
    return LogData(path, topics, {k: np.array(v, dtype=np.int64) for k, v in times.items()},
                   attachments, metadata, events)
