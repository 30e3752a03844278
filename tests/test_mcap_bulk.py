"""The bulk message writer gives the file ``Writer.add_message`` gives, byte for byte."""

import io

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from bbw_mj.logs.mcap_bulk import add_rows


def _writer(chunk_size: int, n_channels: int):
    out = io.BytesIO()
    w = Writer(out, chunk_size=chunk_size, compression=CompressionType.ZSTD,
               enable_crcs=True, enable_data_crcs=True)
    w.start(profile="", library="test")
    sid = w.register_schema("s", "ros2msg", b"float64 x\n")
    ids = [w.register_channel(f"/c{c}", "cdr", sid) for c in range(n_channels)]
    return out, w, ids


def _both(blocks, sizes, chunk_size):
    """The file written message by message, and the file written by add_rows."""
    files = []
    for bulk in (False, True):
        out, w, ids = _writer(chunk_size, len(sizes))
        for times, datas in blocks:
            payloads = list(zip(ids, datas))
            if bulk:
                add_rows(w, times, payloads)
            else:
                for i, t in enumerate(times.tolist()):
                    for cid, d in payloads:
                        w.add_message(cid, t, d[i].tobytes(), t)
        w.add_metadata("m", {"k": "v"})
        w.finish()
        files.append(out.getvalue())
    return files


@settings(max_examples=60, deadline=None)
@given(sizes=st.lists(st.integers(0, 300), min_size=1, max_size=4),
       rows=st.lists(st.integers(0, 40), min_size=1, max_size=5),
       chunk_size=st.integers(1, 4000), seed=st.integers(0, 2**32 - 1),
       unordered=st.booleans())
def test_bulk_file_is_the_message_by_message_file(sizes, rows, chunk_size, seed, unordered):
    rng = np.random.default_rng(seed)
    blocks, t0 = [], 0
    for n in rows:
        times = t0 + np.cumsum(rng.integers(0, 1000, n))
        if unordered:                      # log times need not increase
            rng.shuffle(times)
        t0 = int(times.max()) if n else t0
        datas = [rng.integers(0, 256, (n, s), dtype=np.uint8) for s in sizes]
        blocks.append((times.astype(np.int64), datas))
    plain, bulk = _both(blocks, sizes, chunk_size)
    assert bulk == plain
    messages = list(make_reader(io.BytesIO(bulk), validate_crcs=True).iter_messages())
    assert len(messages) == sum(rows) * len(sizes)


def test_realistic_block_splits_chunks_inside_rows():
    """500 samples of a run's two messages (284 and 196 bytes) in 32 kB chunks."""
    rng = np.random.default_rng(1)
    times = np.arange(500, dtype=np.int64) * 100_000
    datas = [rng.integers(0, 256, (500, s), dtype=np.uint8) for s in (284, 196)]
    plain, bulk = _both([(times, datas)] * 3, (284, 196), 32 * 1024)
    assert bulk == plain
    summary = make_reader(io.BytesIO(bulk)).get_summary()
    assert summary.statistics.message_count == 3000
    assert summary.statistics.chunk_count > 10


def test_bad_payloads_are_refused():
    _, w, ids = _writer(1000, 1)
    with pytest.raises(ValueError, match="uint8"):
        add_rows(w, np.arange(3), [(ids[0], np.zeros((3, 2)))])
    with pytest.raises(ValueError, match="once"):
        add_rows(w, np.arange(3), [(ids[0], np.zeros((3, 2), np.uint8))] * 2)
