"""Message records added to an mcap ``Writer`` in bulk: the bytes ``add_message`` writes.

``Writer.add_message`` builds each record field by field in Python (about 9 µs a
message here), which made the MCAP log 38 % of a compiled run.  :func:`add_rows`
lays out a whole block of fixed-size messages as one numpy structured array and
hands it to the writer's open chunk: the same records, message indices,
statistics and chunk boundaries as one ``add_message`` call per message, byte
for byte (``tests/test_mcap_bulk.py`` writes both ways and compares the files).

It reaches into the writer's private chunk builder and statistics (mcap 1.x's
``Writer``: ``_Writer__chunk_builder``, ``_Writer__statistics``,
``_Writer__chunk_size``, ``_Writer__maybe_finalize_chunk``).  Where those are
absent or unchunked (another mcap version), it falls back to ``add_message``.
"""

from __future__ import annotations

import numpy as np
from mcap.opcode import Opcode
from mcap.records import MessageIndex

#: Bytes of a message record before its data: opcode, record length, channel id,
#: sequence, log time, publish time (MCAP specification, "Message").
RECORD_PREFIX = 1 + 8 + 2 + 4 + 8 + 8
_MESSAGE_FIELDS = 2 + 4 + 8 + 8   # the record length counts these and the data


class PackedMessageIndex(MessageIndex):
    """A chunk's message index whose entries are written in one pass: the bytes of
    ``MessageIndex.write`` (which packs each timestamp and offset by a call of its own)."""

    def write(self, stream) -> None:
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(self.records) * 16)
        stream.write(np.array(self.records, dtype="<u8").reshape(-1).tobytes())
        stream.finish_record()


def _internals(writer):
    """(chunk builder, statistics, chunk size in bytes, finalize check) or None."""
    try:
        builder = writer._Writer__chunk_builder
        stats = writer._Writer__statistics
        size = writer._Writer__chunk_size
        maybe_finalize = writer._Writer__maybe_finalize_chunk
        builder.record_writer.write, builder.message_indices, stats.channel_message_counts
    except AttributeError:
        return None
    if builder is None:
        return None
    return builder, stats, size, maybe_finalize


def _add_span(record, count_field: str, t_min: int, t_max: int, count: int) -> None:
    """Widen ``record``'s message time range to [t_min, t_max] (ns) and add ``count`` to
    its ``count_field``, as add_message does for the chunk builder and the statistics
    (the start time is the first message's when the count is 0)."""
    first = getattr(record, count_field) == 0
    record.message_start_time = t_min if first else min(record.message_start_time, t_min)
    record.message_end_time = max(record.message_end_time, t_max)
    setattr(record, count_field, getattr(record, count_field) + count)


def record_block(log_time_ns: np.ndarray, payloads: list[tuple[int, np.ndarray]]) -> np.ndarray:
    """One structured row per sample: its messages' records in ``payloads`` order.

    ``payloads``: (channel id, uint8 array of shape (n, bytes)) per channel;
    sequence 0, publish time = log time.
    """
    n = len(log_time_ns)
    fields = []
    for c, (_, data) in enumerate(payloads):
        if data.dtype != np.uint8 or data.ndim != 2 or len(data) != n:
            raise ValueError(f"payload {c} is not a uint8 array of {n} rows")
        fields += [(f"op{c}", "u1"), (f"len{c}", "<u8"), (f"channel{c}", "<u2"),
                   (f"sequence{c}", "<u4"), (f"log{c}", "<u8"), (f"publish{c}", "<u8"),
                   (f"data{c}", "u1", (data.shape[1],))]
    block = np.empty(n, dtype=np.dtype(fields))
    for c, (channel_id, data) in enumerate(payloads):
        block[f"op{c}"] = Opcode.MESSAGE
        block[f"len{c}"] = _MESSAGE_FIELDS + data.shape[1]
        block[f"channel{c}"] = channel_id
        block[f"sequence{c}"] = 0
        block[f"log{c}"] = log_time_ns
        block[f"publish{c}"] = log_time_ns
        block[f"data{c}"] = data
    return block


def add_rows(writer, log_time_ns: np.ndarray, payloads: list[tuple[int, np.ndarray]]) -> None:
    """For each sample i, one message per (channel id, ``payload[i]``) in list order at
    log time = publish time = ``log_time_ns[i]`` (ns), sequence 0: what
    ``writer.add_message`` of each message in turn writes, chunks closed at the same
    messages."""
    times = np.asarray(log_time_ns, dtype=np.int64)
    n, n_channels = len(times), len(payloads)
    if n == 0 or n_channels == 0:
        return
    if len({cid for cid, _ in payloads}) != n_channels:
        raise ValueError("add_rows takes each channel once per row")
    internals = _internals(writer)
    if internals is None:
        for i, t in enumerate(times.tolist()):
            for channel_id, data in payloads:
                writer.add_message(channel_id, t, data[i].tobytes(), t)
        return
    builder, stats, chunk_size, maybe_finalize = internals
    blob = memoryview(record_block(times, payloads)).cast("B")
    sizes = np.array([RECORD_PREFIX + d.shape[1] for _, d in payloads], dtype=np.int64)
    row_bytes = int(sizes.sum())
    row_starts = np.arange(n, dtype=np.int64) * row_bytes
    in_row = np.concatenate(([0], np.cumsum(sizes)[:-1]))
    starts = (row_starts[:, None] + in_row[None, :]).ravel()      # message k = i*C + c
    ends = starts + np.tile(sizes, n)
    channel_of = [cid for cid, _ in payloads]
    time_list = times.tolist()
    total, pos = n * n_channels, 0
    while pos < total:
        base = builder.count
        # add_message closes the chunk after the first message that takes it past chunk_size
        last = int(np.searchsorted(ends, chunk_size - base + starts[pos], side="right"))
        last = min(last, total - 1)
        builder.record_writer.write(blob[starts[pos]:ends[last]])
        segment_times = time_list[pos // n_channels:last // n_channels + 1]
        offsets = starts[pos:last + 1] - starts[pos] + base
        order = [(pos + j) % n_channels for j in range(min(n_channels, last - pos + 1))]
        for c in order:                      # indices created in order of first appearance
            k0 = pos + (c - pos) % n_channels
            ks = range(k0, last + 1, n_channels)
            cid = channel_of[c]
            index = builder.message_indices.get(cid)
            if not index:
                index = PackedMessageIndex(channel_id=cid, records=[])
                builder.message_indices[cid] = index
            index.records.extend(zip([time_list[k // n_channels] for k in ks],
                                     offsets[k0 - pos::n_channels].tolist()))
            stats.channel_message_counts[cid] += len(ks)
        t_min, t_max = min(segment_times), max(segment_times)
        count = last - pos + 1
        _add_span(builder, "num_messages", t_min, t_max, count)      # the chunk's
        _add_span(stats, "message_count", t_min, t_max, count)       # and the file's
        maybe_finalize()
        pos = last + 1
    mirror = getattr(writer, "mirror_rows", None)     # a live run's tee (bbw_mj/logs/live.py)
    if mirror is not None:
        mirror(times, payloads)
