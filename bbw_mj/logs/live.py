"""A live run: what the MCAP log writer registers and writes, served over Foxglove's
WebSocket protocol as it is written (docs/live.md).

:class:`MirroredWriter` is the log's mcap ``Writer`` with a tee: every schema, channel
and message it takes (``register_schema``, ``register_channel``, ``add_message`` and
the bulk rows of :func:`bbw_mj.logs.mcap_bulk.add_rows`) goes to the log first and then
to a :class:`LiveServer`, which re-creates each channel in a Foxglove SDK context of
its own (same topic, message encoding, schema name, schema encoding, schema data and
metadata) and logs each payload with the log's log time.  Nothing is fixed per topic.

The SDK's server sends to subscribed clients only, from its own threads; a client that
reads too slowly loses its oldest messages (:data:`BACKLOG_MESSAGES` per client) and
never holds the run up.  A failure of the live stream is printed once and ends the
stream; the log goes on.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from mcap.writer import Writer

from bbw_mj.errors import BbwError

#: Messages queued per client before the oldest is dropped (about 3 s of a 10 kHz run's
#: /sample and /controller; at most ~20 MB per client).
BACKLOG_MESSAGES = 1 << 16
#: s the server stays up after the run while a client is subscribed, so the final
#: /events message and the last chunk reach it.
DRAIN_S = 0.5
#: The WebSocket subprotocol of the SDK's server (Foxglove's ws-protocol, "v1" messages).
SUBPROTOCOL = "foxglove.sdk.v1"


class LiveError(BbwError):
    """The live server could not start (port in use, unknown host, bad port)."""


def url(host: str, port: int) -> str:
    """``ws://host:port``, an IPv6 host in brackets."""
    return f"ws://[{host}]:{port}" if ":" in host else f"ws://{host}:{port}"


class _Subscriptions:
    """The SDK's server listener: how many (client, channel) subscriptions are open."""

    def __init__(self):
        self.count = 0

    def on_subscribe(self, client, channel) -> None:
        self.count += 1

    def on_unsubscribe(self, client, channel) -> None:
        self.count = max(0, self.count - 1)


class LiveServer:
    """A Foxglove WebSocket server on ``host:port`` (port 0: the OS picks one), fed by a
    :class:`MirroredWriter`; :attr:`url` is the bound address."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765):
        if not (isinstance(port, int) and 0 <= port <= 65535):
            raise LiveError(f"--port {port!r}: allowed 0 … 65535 (0: the OS picks one)")
        import foxglove
        self._foxglove = foxglove
        self._context = foxglove.Context()      # this server's channels only, no other sink
        self._listener = _Subscriptions()
        try:
            self._server = foxglove.start_server(
                name="bbw-mj", host=host, port=port, context=self._context,
                server_listener=self._listener, message_backlog_size=BACKLOG_MESSAGES)
        except (RuntimeError, OverflowError, ValueError) as err:
            raise LiveError(f"--live: cannot serve on {url(host, port)}: "
                            f"{str(err).removeprefix('FoxgloveError: ')}") from None
        self.host, self.port = host, self._server.port
        self._schemas: dict[int, object] = {}       # the log's schema id → SDK Schema
        self._channels: dict[int, object] = {}      # the log's channel id → SDK channel
        self.error: str | None = None

    @property
    def url(self) -> str:
        return url(self.host, self.port)

    def _failed(self, what: str, err: Exception) -> None:
        """End the stream after its first failure (printed once); the log goes on."""
        if self.error is None:
            self.error = f"{what}: {type(err).__name__}: {err}"
            print(f"bbw-mj: live stream stopped ({self.error}); the log goes on",
                  file=sys.stderr)

    def schema(self, schema_id: int, name: str, encoding: str, data: bytes) -> None:
        if self.error is None:
            try:
                self._schemas[schema_id] = self._foxglove.Schema(
                    name=name, encoding=encoding, data=bytes(data))
            except Exception as err:  # noqa: BLE001 - the log must not fail with it
                self._failed(f"schema {name}", err)

    def channel(self, channel_id: int, topic: str, message_encoding: str, schema_id: int,
                metadata: dict | None = None) -> None:
        """Advertise a channel (schema id 0: schemaless, as in MCAP)."""
        if self.error is None:
            try:
                self._channels[channel_id] = self._context._create_channel(
                    topic, message_encoding=message_encoding,
                    schema=self._schemas.get(schema_id) if schema_id else None,
                    metadata=dict(metadata or {}))
            except Exception as err:  # noqa: BLE001
                self._failed(f"channel {topic}", err)

    def message(self, channel_id: int, log_time: int, data: bytes) -> None:
        if self.error is None:
            try:
                channel = self._channels[channel_id]
                if channel.has_sinks():
                    channel.log(bytes(data), int(log_time))
            except Exception as err:  # noqa: BLE001
                self._failed("message", err)

    def rows(self, log_time_ns: np.ndarray, payloads: list[tuple[int, np.ndarray]]) -> None:
        """The messages of :func:`bbw_mj.logs.mcap_bulk.add_rows`, in its order."""
        if self.error is not None:
            return
        try:
            live = [(self._channels[cid], data) for cid, data in payloads]
            live = [(ch, data.tobytes(), data.shape[1]) for ch, data in live if ch.has_sinks()]
            if not live:
                return
            for i, t in enumerate(np.asarray(log_time_ns, dtype=np.int64).tolist()):
                for channel, blob, size in live:
                    channel.log(blob[i * size:(i + 1) * size], t)
        except Exception as err:  # noqa: BLE001
            self._failed("rows", err)

    def close(self) -> None:
        """Stop the server, after :data:`DRAIN_S` if a client is subscribed (a second
        Ctrl-C cuts that wait short; the log is finished by then)."""
        if self._server is None:
            return
        try:
            if self._listener.count and self.error is None:
                time.sleep(DRAIN_S)
        except KeyboardInterrupt:
            pass
        finally:
            for channel in self._channels.values():
                channel.close()
            self._server.stop()
            self._server = None


class MirroredWriter(Writer):
    """An mcap ``Writer`` that hands every schema, channel and message it writes to
    ``mirror`` (a :class:`LiveServer`) after writing it."""

    def __init__(self, output, *, mirror: LiveServer, **options):
        super().__init__(output, **options)
        self.mirror = mirror

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema_id = super().register_schema(name, encoding, data)
        self.mirror.schema(schema_id, name, encoding, data)
        return schema_id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata=None) -> int:
        channel_id = super().register_channel(topic, message_encoding, schema_id,
                                              metadata or {})
        self.mirror.channel(channel_id, topic, message_encoding, schema_id, metadata)
        return channel_id

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        super().add_message(channel_id, log_time, data, publish_time, sequence)
        self.mirror.message(channel_id, log_time, data)

    def mirror_rows(self, log_time_ns: np.ndarray, payloads) -> None:
        """Called by :func:`~bbw_mj.logs.mcap_bulk.add_rows` after it wrote the rows itself."""
        self.mirror.rows(log_time_ns, payloads)
