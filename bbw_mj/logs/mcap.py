"""MCAP logs of runs: a streaming writer (a loop sink) and a reader into numpy arrays.

Layout (docs/logs.md):

* ``/sample``: one message per control sample, log_time = publish_time =
  simulation time in ns, encoded as CDR with a ``ros2msg`` schema
  (``bbw_mj/Sample``: ``time`` in s, then one nested message per group of the
  loop's channels, :func:`sample_groups`), the unit of every field in the schema's
  comments; Foxglove decodes and plots it natively
  (``/sample.piston.piston_position``);
* ``/controller``: the controller's named internal terms, CDR with a schema
  made from the first sample's names (JSON for names ROS does not allow);
* ``/tf``, ``/scene/rig``, ``/scene/state``: the rig for Foxglove's 3D panel in
  Foxglove's protobuf schemas, when the sink is given a ``scene``
  (:mod:`bbw_mj.logs.scene3d`); :func:`read_log` skips them;
* ``/events``: run start, MuJoCo warnings and the final status with its
  diagnostic message (``ok``, ``diverged``, ``interrupted``, ``error``), JSON;
* attachments: ``model.xml`` (compiled MJCF of the run), ``params.toml``
  (the complete resolved parameter set), ``scenario.toml``;
* metadata ``run``: bbw-mj, mujoco, numpy, Python versions, git commit, seed,
  command line;
* zstd chunks of about 0.05 s of simulated time, so a killed run loses little;
  the file is finished (summary, CRCs) on every normal end, on Ctrl-C and on an
  error such as a divergence.

CDR carries NaN and infinities as they are.  The reader also reads the
earlier layout (one JSON message per group topic, non-finite numbers as null).
"""

from __future__ import annotations

import json
import os
import re
import struct
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bbw_mj.errors import BbwError
from bbw_mj.logs.mcap_bulk import add_rows
from bbw_mj.logs.scene3d import TOPICS as SCENE_TOPICS



def sample_groups(units) -> dict[str, tuple[str, ...]]:
    """Group → the channels it carries: the nested messages of a ``/sample`` message (and,
    in the earlier layout, one topic each).  ``units`` is the loop's channel table
    (``bbw_mj.loop.channels.CHANNELS``, whose ``groups`` come from the channels'
    declarations); a plain name → unit mapping puts every channel but ``time`` into
    one group, ``/channels``."""
    groups = getattr(units, "groups", None)
    if groups is None:
        return {"/channels": tuple(name for name in units if name != "time")}
    return dict(groups)


SIM_TIME_PER_CHUNK = 0.05  # s of simulated time per zstd chunk (a kill loses at most this)
SAMPLE_TOPIC = "/sample"
#: CDR encapsulation header: plain CDR, little endian (what ROS 2 writes).
CDR_LE = b"\x00\x01\x00\x00"
#: Field names a ros2msg schema allows (lower case, no double or trailing underscore).
ROS_FIELD_NAME = re.compile(r"^(?!.*__)(?!.*_$)[a-z][a-z0-9_]*$")
_MSG_RULE = "=" * 80


class LogError(BbwError):
    """A file is not a readable bbw-mj MCAP log."""


def _json_number(x: float) -> str:
    """``x`` as json.dumps writes a float, non-finite as null (x - x is 0 only if finite)."""
    return float.__repr__(x) if x - x == 0.0 else "null"


def _json_template(keys) -> str:
    """``'{"time": %s, "k1": %s, ...}'``: the layout json.dumps gives the same keys."""
    keys = (json.dumps(k).replace("%", "%%") for k in ("time", *keys))
    return "{" + ", ".join(f"{k}: %s" for k in keys) + "}"


def controller_json_schema(keys) -> dict:
    """The JSON schema of the controller's terms where ROS names do not fit: every field a
    ``number`` in ``properties`` (what Foxglove's JSON-schema parser reads: one type name
    per field), non-finite values written as null."""
    return {"title": "bbw_mj.controller", "type": "object",
            "description": "controller internals, SI units; null where a value is not finite",
            "properties": {k: {"type": "number"} for k in ("time", *keys)}}


def _group_type(topic: str) -> str:
    """'/hydraulics' → 'bbw_mj/Hydraulics' (the nested message type of a group)."""
    return "bbw_mj/" + topic.strip("/").capitalize()


def sample_schema(units: dict) -> str:
    """The ros2msg definition of ``bbw_mj/Sample``: time, then one nested message per group
    (:func:`sample_groups`)."""
    groups = sample_groups(units)
    lines = ["# One control sample of a bbw-mj run (SI units).", "float64 time  # s, simulation time"]
    lines += [f"{_group_type(t)} {t.strip('/')}" for t in groups]
    for topic, fields in groups.items():
        lines += [_MSG_RULE, f"MSG: {_group_type(topic)}"]
        lines += [f"float64 {f}  # {units.get(f, '')}".rstrip() for f in fields]
    return "\n".join(lines) + "\n"


def flat_schema(name: str, fields) -> str:
    """A ros2msg definition of ``time`` and float64 ``fields`` (the controller's terms)."""
    lines = [f"# {name}: controller internals, SI units", "float64 time  # s, simulation time"]
    return "\n".join(lines + [f"float64 {f}" for f in fields]) + "\n"


def schema_fields(text: str) -> list[tuple[str | None, str]]:
    """(group, field) of every float64 of one of these ros2msg definitions, in wire order.

    Only the layout this module writes: float64 fields, and nested message
    fields of types defined in the ``MSG:`` sections (group None: top level).
    """
    sections, current = {None: []}, None
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if line.startswith("MSG:"):
            current = line[4:].strip()
            sections[current] = []
        elif not line.startswith("==="):
            words = line.split()
            if len(words) < 2:
                raise LogError(f"schema line {raw!r} is not 'TYPE NAME'")
            sections[current].append((words[0], words[1]))
    out = []
    for kind, name in sections[None]:
        if kind == "float64":
            out.append((None, name))
        elif kind in sections:
            out += [(name, f) for k, f in sections[kind] if k == "float64"]
        else:
            raise LogError(f"schema field type {kind!r} is not one this reader knows")
    return out


def _with_header(header: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """uint8 rows: ``header`` then the bytes of each row of ``rows``."""
    out = np.empty((len(rows), len(header) + rows.itemsize * rows.shape[1]), dtype=np.uint8)
    out[:, :len(header)] = header
    out[:, len(header):] = rows.view(np.uint8).reshape(len(rows), -1)
    return out


class McapSink:
    """Streams a run into an MCAP file (a :class:`bbw_mj.loop.simulate.Sink`)."""

    def __init__(self, path: str | Path, *, units: dict, attachments: dict[str, tuple[str, bytes]],
                 metadata: dict[str, str], mirror=None, scene=None):
        """``mirror``: a live run's LiveServer, which gets all the writer writes;
        ``scene``: the 3D channels (a :class:`bbw_mj.logs.scene3d.SceneChannels`), or
        None for none."""
        self.path = Path(path)
        self.mirror = mirror
        self.scene = scene
        self.units = units
        self.attachments = attachments
        self.metadata = metadata
        self._writer = None
        self._file = None
        self._warned: dict[str, int] = {}

    def start(self, info: dict) -> None:
        from mcap.writer import CompressionType, Writer
        groups = sample_groups(self.units)
        n_fields = 1 + sum(len(v) for v in groups.values())
        per_sample = 8 * n_fields + 8 * 24 + 120  # bytes: sample, controller terms, records
        chunk = int(max(32 * 1024, SIM_TIME_PER_CHUNK / info["control_period"] * per_sample))
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        if self.mirror is not None:
            from functools import partial

            from bbw_mj.logs.live import MirroredWriter
            Writer = partial(MirroredWriter, mirror=self.mirror)
        w = self._writer = Writer(self._file, chunk_size=chunk, compression=CompressionType.ZSTD,
                                  enable_crcs=True, enable_data_crcs=True)
        w.start(profile="", library="bbw-mj")
        sid = w.register_schema("bbw_mj/Sample", "ros2msg", sample_schema(self.units).encode())
        self._sample_channel = w.register_channel(SAMPLE_TOPIC, "cdr", sid)
        self._sample_fields = [f for fields in groups.values() for f in fields]
        self._sample_struct = struct.Struct(f"<{n_fields}d")
        self._ctrl_channels = {}
        sid = w.register_schema("bbw_mj.event", "jsonschema", json.dumps(
            {"title": "bbw_mj.event", "type": "object",
             "properties": {"time": {"type": "number"}, "kind": {"type": "string"},
                            "message": {"type": "string"}}}).encode())
        # latching: a live server keeps the events for viewers who join later
        self._event_channel = w.register_channel("/events", "json", sid, {"latching": "1"})
        if self.scene is not None:
            self.scene.start(w, info["control_period"])
        now = time.time_ns()
        for name, (media, data) in self.attachments.items():
            w.add_attachment(create_time=now, log_time=0, name=name, media_type=media, data=data)
        w.add_metadata("run", dict(self.metadata))
        w.add_metadata("info", {k: str(v) for k, v in info.items()})
        self._event(0.0, "start", f"run of {info.get('duration', 0):g} s started")
        self._last_time = 0.0

    def _controller_channel(self, keys: tuple):
        """(channel id, struct or None, JSON template or None) for one set of term names.

        CDR when every name is a valid ros2msg field name, JSON otherwise; a new
        set of names (a controller whose terms change) gets a channel of its own.
        """
        w = self._writer
        if keys and "time" not in keys and all(ROS_FIELD_NAME.match(k) for k in keys):
            name = "bbw_mj/ControllerTerms"
            sid = w.register_schema(name, "ros2msg", flat_schema(name, keys).encode())
            cid = w.register_channel("/controller", "cdr", sid)
            entry = (cid, struct.Struct(f"<{1 + len(keys)}d"), None)
        else:
            sid = w.register_schema("bbw_mj.controller", "jsonschema",
                                    json.dumps(controller_json_schema(keys)).encode())
            cid = w.register_channel("/controller", "json", sid)
            entry = (cid, None, _json_template(keys))
        self._ctrl_channels[keys] = entry
        return entry

    def _event(self, t: float, kind: str, message: str) -> None:
        ns = int(round(t * 1e9))
        self._writer.add_message(self._event_channel, ns, json.dumps(
            {"time": t, "kind": kind, "message": message}).encode(), ns)

    def sample(self, index: int, values: dict, terms: dict) -> None:
        t = values["time"]
        ns = int(round(t * 1e9))
        add = self._writer.add_message
        add(self._sample_channel, ns,
            CDR_LE + self._sample_struct.pack(t, *[values[f] for f in self._sample_fields]), ns)
        keys = tuple(terms)
        cid, packer, template = self._ctrl_channels.get(keys) or self._controller_channel(keys)
        if packer is not None:
            data = CDR_LE + packer.pack(t, *map(float, terms.values()))
        else:
            data = (template % (_json_number(t),
                                *[_json_number(float(v)) for v in terms.values()])).encode()
        add(cid, ns, data, ns)
        self._last_time = t
        if self.scene is not None:
            self.scene.offer(index, values)
            if (index + 1) % self.scene.flush_every == 0:
                self.scene.flush()

    def samples(self, start: int, rows: np.ndarray, terms: np.ndarray, terms_of) -> None:
        """A chunk of samples at once: ``rows`` (one per sample, columns in the order of
        ``units``, SI) and the controller's ``terms`` rows, turned into named terms by
        ``terms_of``; the same messages, byte for byte, as :meth:`sample` of each row."""
        if not len(rows):
            return
        names = list(self.units)
        keys = tuple(terms_of(terms[0]))
        entry = self._ctrl_channels.get(keys)
        if entry is None:            # a new set of names: registered after its first /sample,
            self.sample(start, dict(zip(names, rows[0].tolist())), terms_of(terms[0]))
            start, rows, terms = start + 1, rows[1:], terms[1:]     # as sample() does it
            entry = self._ctrl_channels[keys]
            if not len(rows):
                return
        cid, packer, _ = entry
        if packer is None or len(keys) != terms.shape[1]:        # JSON terms: row by row
            for i in range(len(rows)):
                self.sample(start + i, dict(zip(names, rows[i].tolist())), terms_of(terms[i]))
            return
        if self.scene is None:
            self._bulk(names, cid, rows, terms)
            return
        scene, flush = self.scene, self.scene.flush_every
        ends = [*range(flush - 1 - start % flush, len(rows) - 1, flush), len(rows) - 1]
        a = 0
        for i in ends:                 # up to each flush point: the rows, then the 3D messages
            self._bulk(names, cid, rows[a:i + 1], terms[a:i + 1])
            for k in range((-(start + a)) % scene.every + a, i + 1, scene.every):
                scene.offer(start + k, dict(zip(names, rows[k].tolist())))
            if (start + i + 1) % flush == 0:
                scene.flush()
            a = i + 1
        scene.last(start + len(rows) - 1, dict(zip(names, rows[-1].tolist())))

    def _bulk(self, names, cid, rows, terms) -> None:
        """The /sample and /controller messages of ``rows`` (CDR terms) in one block."""
        if not len(rows):
            return
        t = rows[:, names.index("time")]
        sample_cols = [names.index("time")] + [names.index(f) for f in self._sample_fields]
        sample_bytes = np.ascontiguousarray(rows[:, sample_cols], dtype="<f8")
        term_bytes = np.empty((len(rows), 1 + terms.shape[1]), dtype="<f8")
        term_bytes[:, 0] = t
        term_bytes[:, 1:] = terms
        ns = np.rint(t * 1e9).astype(np.int64)       # int(round(t * 1e9)) of each, as sample()
        header = np.frombuffer(CDR_LE, dtype=np.uint8)
        add_rows(self._writer, ns, [
            (self._sample_channel, _with_header(header, sample_bytes)),
            (cid, _with_header(header, term_bytes))])
        self._last_time = float(t[-1])

    def warning(self, t: float, text: str) -> None:
        """Record a MuJoCo (or other) warning as an event."""
        if self._writer is not None:
            self._event(t, "warning", text)

    def finish(self, status: str, message: str = "") -> None:
        if self._writer is None:
            return
        try:
            if self.scene is not None:
                self.scene.finish()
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
    #: the 3D channels' message counts by topic (their messages are not read into arrays)
    scene_messages: dict[str, int] = field(default_factory=dict)

    def channels(self) -> dict[str, np.ndarray]:
        """The loop's channels by name (as in ``SimResult.channels``)."""
        out = {}
        for topic, fields in self.topics.items():
            if topic == "/controller":
                continue
            for name, arr in fields.items():
                out[name] = arr
        return out

    def require(self, names) -> dict[str, np.ndarray]:
        """The channels ``names`` (a dict, as :meth:`channels`), LogError if one is missing
        or their lengths differ (a log of another layout, or hand-made)."""
        ch = self.channels()
        missing = [n for n in names if n not in ch]
        if missing:
            raise LogError(f"{self.path}: no channel {missing[0]} (not a bbw-mj run log "
                           "of this layout)")
        if len({len(ch[n]) for n in names}) > 1:
            raise LogError(f"{self.path}: channels of unequal length (a damaged log)")
        return ch

    @property
    def samples(self) -> int:
        """Number of control samples (0 for a run stopped before its first sample)."""
        return max((len(f["time"]) for t, f in self.topics.items()
                    if t != "/controller" and "time" in f), default=0)

    @property
    def controller_terms(self) -> dict[str, np.ndarray]:
        return self.topics.get("/controller", {})

    @property
    def status(self) -> str:
        ends = [e for e in self.events if e["kind"] not in ("start", "warning")]
        return ends[-1]["kind"] if ends else "unfinished"

    def attachment_text(self, name: str) -> str:
        """The UTF-8 text of attachment ``name``; LogError naming log and attachment if it
        is absent or not UTF-8."""
        if name not in self.attachments:
            raise LogError(f"{self.path}: no {name} attachment (not a bbw-mj run log)")
        try:
            return self.attachments[name].decode("utf-8")
        except UnicodeDecodeError as err:
            raise LogError(f"{self.path}:{name}: attachment is not UTF-8 text "
                           f"({err.reason} at byte {err.start})") from None

    @property
    def params_toml(self) -> str:
        return self.attachment_text("params.toml")

    def to_pandas(self):
        """One DataFrame of all channels, indexed by time (needs pandas)."""
        import pandas as pd
        return pd.DataFrame(self.channels()).set_index("time")


_ATTACHMENT, _FOOTER = 0x09, 0x02


class _Truncated(LogError):
    """The file ends before its footer (a killed run)."""


def check_attachment_crcs(path: Path) -> None:
    """Check the CRC32 of every top-level attachment record (mcap's reader skips them).

    Walks the records by their lengths and stops at the footer or at a record cut
    off by the end of the file (a killed run: the record reader deals with it).
    Raises LogError naming the log and the attachment on a mismatch.
    """
    u32, u64 = struct.Struct("<I"), struct.Struct("<Q")
    with open(path, "rb") as fh:
        size = os.fstat(fh.fileno()).st_size
        pos = 8
        fh.seek(pos)
        while pos + 9 <= size:
            head = fh.read(9)
            opcode, (length,) = head[0], u64.unpack(head[1:])
            if opcode == _FOOTER or pos + 9 + length > size:
                return
            if opcode != _ATTACHMENT:
                fh.seek(length, os.SEEK_CUR)
                pos += 9 + length
                continue
            body = fh.read(length)
            pos += 9 + length
            try:
                (n,) = u32.unpack_from(body, 16)
                name = body[20:20 + n].decode("utf-8", "replace")
                off = 20 + n
                (n,) = u32.unpack_from(body, off)
                off += 4 + n
                (n,) = u64.unpack_from(body, off)
                off += 8 + n
                (crc,) = u32.unpack_from(body, off)
            except struct.error:
                raise LogError(f"{path}: an attachment record is malformed (its fields "
                               "overrun its length)") from None
            if crc != 0 and zlib.crc32(body[:off]) != crc:
                raise LogError(f"{path}:{name}: attachment CRC mismatch (the file is damaged)")


def check_summary_crc(path: Path) -> None:
    """Check the footer's CRC32 of the summary section (indexes that other MCAP tools
    use; mcap's reader does not check it).  A file that does not end in the MCAP
    magic (a killed run) has no footer to check."""
    size = path.stat().st_size
    footer = size - 8 - 29           # the footer record: opcode, length, 8 + 8 + 4 bytes
    with open(path, "rb") as fh:
        if footer < 8:
            return
        fh.seek(footer)
        tail = fh.read()
        if tail[-8:] != b"\x89MCAP0\r\n" or tail[0] != _FOOTER:
            return
        summary_start, _, crc = struct.unpack("<QQI", tail[9:29])
        start = summary_start or footer
        if crc == 0:
            return
        if not 8 <= start <= footer:
            raise LogError(f"{path}: damaged footer (summary offset {summary_start} outside "
                           "the file)")
        fh.seek(start)
        if zlib.crc32(fh.read(size - 12 - start)) != crc:
            raise LogError(f"{path}: summary CRC mismatch (the file's index is damaged)")


class _ExactReads:
    """A file whose short read is the end of the file: mcap's reader takes a record cut
    by the end of a killed run's file for a whole one and fails parsing it."""

    def __init__(self, file):
        self._file = file

    def read(self, size: int = -1) -> bytes:
        from mcap.exceptions import EndOfFile
        data = self._file.read(size)
        if size is not None and 0 < size and len(data) < size:
            raise EndOfFile()
        return data

    def __getattr__(self, name):
        return getattr(self._file, name)


def _records(path: Path, stream: bool):
    """Yield ('message', (channel id, topic, encoding, schema bytes), message),
    ('attachment', name, data) and ('metadata', name, dict), reading record by record
    with mcap's stream reader, which checks chunk CRCs and the data-section CRC.
    ``stream`` accepts a file that ends early (a killed run): what was read is kept;
    otherwise a file without its footer is an error."""
    from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    schemas, channels = {}, {}
    footer = False
    with open(path, "rb") as f:
        for record in StreamReader(_ExactReads(f), skip_magic=False, emit_chunks=False, validate_crcs=True,
                                   record_size_limit=os.fstat(f.fileno()).st_size).records:
            if isinstance(record, Schema):
                schemas[record.id] = record.data
            elif isinstance(record, Channel):
                channels[record.id] = (record.id, record.topic, record.message_encoding,
                                       schemas.get(record.schema_id, b""))
            elif isinstance(record, Message):
                if record.channel_id not in channels:
                    raise LogError(f"a message on channel {record.channel_id}, which no "
                                   "channel record defines")
                yield "message", channels[record.channel_id], record
            elif isinstance(record, Attachment):
                yield "attachment", record.name, record.data
            elif isinstance(record, Metadata):
                yield "metadata", record.name, record.metadata
            elif isinstance(record, Footer):
                footer = True
    if not footer and not stream:
        raise _Truncated("the file ends before its footer")


def _decode_cdr(schema: bytes, payloads: list[bytes]):
    """{(group, field): column} of a channel's CDR messages (float64 fields only)."""
    fields = schema_fields(schema.decode())
    size = 4 + 8 * len(fields)
    if any(len(p) != size or p[:4] != CDR_LE for p in payloads):
        raise LogError(f"a message does not match its schema "
                       f"({len(fields)} little-endian float64 fields)")
    table = np.frombuffer(b"".join(p[4:] for p in payloads), dtype="<f8")
    table = table.reshape(len(payloads), len(fields))
    return {key: table[:, j].copy() for j, key in enumerate(fields)}


def _merge(parts):
    """One topic's arrays from its channels' (log times, {field: column}), in log-time order;
    a field a channel lacks is NaN there."""
    if len(parts) == 1 and np.all(np.diff(parts[0][0]) >= 0):
        return parts[0]          # the usual case: one channel, already in order (no copies)
    names = list(dict.fromkeys(k for _, cols in parts for k in cols))
    times = np.concatenate([t for t, _ in parts])
    cols = {k: np.concatenate([c.get(k, np.full(len(t), np.nan)) for t, c in parts])
            for k in names}
    order = np.argsort(times, kind="stable")
    return times[order], {k: v[order] for k, v in cols.items()}


def _event(data: bytes) -> dict:
    """One /events message as a dict with a numeric time and str kind and message."""
    e = json.loads(data)
    if (not isinstance(e, dict) or not isinstance(e.get("kind"), str)
            or not isinstance(e.get("message"), str)
            or isinstance(e.get("time"), bool) or not isinstance(e.get("time"), (int, float))):
        raise LogError("an /events message is not {time: number, kind: str, message: str}")
    return e


def _json_columns(payloads: list[bytes]) -> dict[str, np.ndarray]:
    """{field: column} of a channel's JSON messages (objects of numbers or null)."""
    msgs = [json.loads(p) for p in payloads]
    if not all(isinstance(m, dict) for m in msgs):
        raise LogError("a message is not a JSON object")
    keys = list(dict.fromkeys(k for m in msgs for k in m))
    try:
        return {k: np.array([np.nan if m.get(k) is None else m[k] for m in msgs], dtype=float)
                for k in keys}
    except (TypeError, ValueError) as err:
        raise LogError(f"a field is not a number ({err})") from None


def read_log(path: str | Path, *, stream: bool = False) -> LogData:
    """Read a log into arrays, checking every CRC it holds (chunks, data section,
    attachments, summary); any damage is a :class:`LogError` naming the log.

    ``stream=True`` reads a truncated file (a killed run) up to its last complete
    record.  A run stopped before its first sample reads as a log of 0 samples.
    """
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such file")
    if not path.is_file():
        raise LogError(f"{path}: not a regular file")
    with open(path, "rb") as fh:
        if fh.read(8) != b"\x89MCAP0\r\n":
            raise LogError(f"{path}: not an MCAP file (bad magic)")
    check_attachment_crcs(path)
    check_summary_crc(path)
    by_channel: dict[int, tuple] = {}          # id → (topic, encoding, schema, payloads, times)
    attachments, metadata = {}, {}
    events, scene_messages = [], {}
    from mcap.exceptions import EndOfFile, RecordLengthLimitExceeded
    try:
        for kind, name, payload in _records(path, stream):
            if kind == "message":
                cid, topic, encoding, schema = name
                if topic == "/events":
                    events.append(_event(payload.data))
                    continue
                if topic in SCENE_TOPICS and encoding == "protobuf":
                    scene_messages[topic] = scene_messages.get(topic, 0) + 1
                    continue                 # the 3D channels: for Foxglove, not arrays
                entry = by_channel.setdefault(cid, (topic, encoding, schema, [], []))
                entry[3].append(payload.data)
                entry[4].append(payload.log_time)
            elif kind == "attachment":
                attachments[name] = bytes(payload)
            else:
                metadata[name] = dict(payload)
    except (_Truncated, EndOfFile, RecordLengthLimitExceeded) as err:
        if not stream:     # a killed run: what was read is kept in stream mode
            raise LogError(f"{path}: truncated MCAP ({type(err).__name__}: {err}); "
                           "a killed run can be read with stream=True") from None
    except Exception as err:     # CRC mismatch, bad JSON, broken record: damage
        raise LogError(f"{path}: damaged log ({type(err).__name__}: {err})") from None
    parts: dict[str, list] = {}
    for topic, encoding, schema, payloads, times in by_channel.values():
        t = np.array(times, dtype=np.int64)
        if encoding == "cdr":
            try:
                cols = _decode_cdr(schema, payloads)
                if topic == SAMPLE_TOPIC and (None, "time") not in cols:
                    raise LogError("its schema has no top-level 'time'")
            except (LogError, UnicodeDecodeError) as err:
                raise LogError(f"{path}: channel {topic} is not a bbw-mj CDR layout: "
                               f"{err}") from None
            groups = dict.fromkeys(g for g, _ in cols)
            for g in groups:             # /sample: one array set per group, each with time
                name = topic if g is None else f"/{g}"
                # Each group owns its time arrays (no aliasing between groups).
                sub = {"time": cols[(None, "time")].copy()} if g is not None else {}
                sub.update({f: c for (gg, f), c in cols.items() if gg == g})
                parts.setdefault(name, []).append((t.copy(), sub))
        elif encoding == "json":
            try:
                cols = _json_columns(payloads)
            except (LogError, ValueError) as err:
                raise LogError(f"{path}: a {topic} message is not a bbw-mj JSON layout "
                               f"({err})") from None
            parts.setdefault(topic, []).append((t, cols))
        else:
            raise LogError(f"{path}: channel {topic} has message encoding {encoding!r}; "
                           "bbw-mj logs use cdr and json")
    topics, log_times = {}, {}
    for name, p in parts.items():
        if name == SAMPLE_TOPIC:          # only its groups carry fields
            continue
        if any("time" not in c for _, c in p):
            raise LogError(f"{path}: topic {name} has no 'time' field")
        log_times[name], topics[name] = _merge(p)
    return LogData(path, topics, log_times, attachments, metadata, events, scene_messages)
