"""One MCAP file, written by its own thread: a control cycle only queues a message, never waits for the disk.

:class:`McapRecorder` takes ``(topic, schema, team time, message)``, or a function building a cycle's messages
(:meth:`McapRecorder.defer`), from any thread through a bounded :class:`~rhlf.runtime.outbox.Outbox` (a full queue drops the oldest item and counts it in
:attr:`McapRecorder.dropped`, as the run log drops rows); its writer thread encodes (JSON, or ROS 2 CDR for the
``ros2`` channels), registers each schema and channel the first time it is used, and writes zstd-compressed
chunks. Messages are stamped with team time (``log_time`` = ``publish_time``, ns). Metadata records (the run's
code version, configuration, seeds, robots) go through the same queue. :meth:`McapRecorder.close` writes what is
queued (at most 5 s) and the file's summary and index, so any MCAP reader opens it; a process killed before
that leaves a file without summary that readers still read from its chunks.

Needs the ``record`` extra (``mcap``, ``mcap-ros2-support``): :func:`recording_available`.
"""
from __future__ import annotations

import json
import logging
import threading
from pathlib import Path
from typing import Callable, Iterable, Mapping

from rhlf.runtime.outbox import Outbox

from .schemas import SCHEMAS

log = logging.getLogger(__name__)

#: Items a recorder's queue holds (a cycle's messages are one item, each link record one): about 30 s of three
#: robots at 10 Hz.
QUEUE_MESSAGES = 4000
RECORD_HINT = "recordings need the record extra: pip install 'aria-link-rhlf[record]' (mcap, mcap-ros2-support)"


def recording_available() -> bool:
    """True when the ``mcap`` package can be imported."""
    try:
        import mcap.writer  # noqa: F401
    except ImportError:
        return False
    return True


class McapRecorder:
    """An MCAP file being written (see the module docstring). Thread-safe; use as a context manager."""

    def __init__(self, path: str | Path, queue_messages: int = QUEUE_MESSAGES, chunk_size: int = 256 * 1024) -> None:
        from mcap.writer import CompressionType, Writer
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        self._writer = Writer(self._f, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="rhlf recording")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._ros2: dict[str, object] = {}
        self._seq: dict[int, int] = {}
        self.messages = 0
        """Messages written to the file so far."""
        self._lock = threading.Lock()
        self._closed = False
        self._queue: Outbox[tuple] = Outbox(self._handle, queue_messages, f"recording {self.path.name}")

    @property
    def dropped(self) -> int:
        """Messages dropped because the queue was full (the disk did not keep up)."""
        return self._queue.dropped

    @property
    def errors(self) -> int:
        """Queue items the writer thread failed on (logged)."""
        return self._queue.errors

    def write(self, topic: str, schema: str, t_s: float, message: Mapping) -> None:
        """Queue a JSON message of schema ``schema`` (a name in :data:`~rhlf.recording.schemas.SCHEMAS`) on
        ``topic`` at team time ``t_s`` (s); never waits."""
        self._queue.offer(("json", topic, schema, t_s, message))

    def write_ros2(self, topic: str, type_name: str, t_s: float, message: Mapping) -> None:
        """Queue a ROS 2 message (``type_name`` one of :data:`~rhlf.recording.ros2.DEFINITIONS`, ``message`` its
        fields as nested dicts) on ``topic``, CDR-encoded by the writer thread."""
        self._queue.offer(("ros2", topic, type_name, t_s, message))

    def defer(self, build: Callable[..., Iterable[tuple]], *args) -> None:
        """Queue ``build(*args)``, called by the writer thread, which yields ``("json", topic, schema, t_s,
        message)`` or ``("ros2", topic, type_name, t_s, message)`` items: the control thread only hands over the
        cycle's values, the messages are built off its path (one queue item per call)."""
        self._queue.offer(("call", build, args, 0.0, None))

    def metadata(self, name: str, data: Mapping[str, object]) -> None:
        """Queue a metadata record (values written as text; non-text values as JSON)."""
        self._queue.offer(("meta", name, None, 0.0, {k: v if isinstance(v, str) else json.dumps(v)
                                                      for k, v in data.items()}))

    def flush(self, timeout_s: float = 5.0) -> bool:
        """Wait until every queued message has been handed to the file (True if so)."""
        return self._queue.drain(timeout_s)

    # ------------------------------------------------------------------ the writer thread
    def _channel(self, kind: str, topic: str, schema: str) -> int:
        cid = self._channels.get(topic)
        if cid is not None:
            return cid
        if kind == "json":
            sid = self._schemas.get(schema)
            if sid is None:
                sid = self._writer.register_schema(schema, "jsonschema", json.dumps(SCHEMAS[schema]).encode())
                self._schemas[schema] = sid
            cid = self._writer.register_channel(topic, "json", sid)
        else:
            from .ros2 import schema_text
            key = f"ros2:{schema}"
            sid = self._schemas.get(key)
            if sid is None:
                sid = self._writer.register_schema(schema, "ros2msg", schema_text(schema).encode())
                self._schemas[key] = sid
            cid = self._writer.register_channel(topic, "cdr", sid)
        self._channels[topic] = cid
        self._seq[cid] = 0
        return cid

    def _encode(self, kind: str, schema: str, message: Mapping) -> bytes:
        if kind == "json":
            return json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
        from .ros2 import encoder
        enc = self._ros2.get(schema)
        if enc is None:
            enc = self._ros2[schema] = encoder(schema)
        return enc(message)

    def _handle(self, item: tuple) -> None:
        if item[0] == "call":
            for sub in item[1](*item[2]):
                self._handle(sub)
            return
        kind, topic, schema, t_s, message = item
        with self._lock:
            if self._closed:
                return
            if kind == "meta":
                self._writer.add_metadata(topic, dict(message))
                return
            data = self._encode(kind, schema, message)
            cid = self._channel(kind, topic, schema)
            ns = max(int(round(t_s * 1e9)), 0)
            self._seq[cid] += 1
            self._writer.add_message(cid, log_time=ns, data=data, publish_time=ns, sequence=self._seq[cid])
            self.messages += 1

    def close(self) -> None:
        """Write what is queued (at most 5 s), the summary and index, and close the file (idempotent)."""
        self._queue.close(5.0)
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.finish()
            finally:
                self._f.close()
        if self.dropped:
            log.warning("recording %s: %d message(s) dropped (the disk did not keep up)", self.path, self.dropped)

    def __enter__(self) -> "McapRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
