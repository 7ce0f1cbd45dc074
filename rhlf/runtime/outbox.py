"""Work that may wait for I/O, taken off the thread that must not: a bounded queue and a writer thread.

An agent's control cycle runs in the client's serial reader thread; it must never wait for the team bus (a
Zenoh put can block on a congested network) or for the disk. :class:`Outbox` takes items from any thread
without blocking (:meth:`Outbox.offer`), and a writer thread hands them, in order, to a function that may
block. When the queue is full the oldest item that a newer one supersedes is dropped (else the oldest), and
counted in :attr:`Outbox.dropped`: under a stalled bus an old posture is worth nothing once a newer one
waits, while a state change is kept as long as possible. :class:`QueuedPublisher` is a team-bus endpoint
whose ``publish`` goes through an Outbox; everything else (subscribing, rejecting, statistics) is the
endpoint's own. :func:`logging_without_blocking` does the same for the process's diagnostic log.
"""
from __future__ import annotations

import logging
import logging.handlers
import queue
import threading
import time
from collections import deque
from contextlib import contextmanager
from typing import Callable, Generic, Iterator, TypeVar

from .messages import Message

log = logging.getLogger(__name__)

T = TypeVar("T")

#: Items an agent's outbox holds: several seconds of postures and states at 10 Hz.
OUTBOX_SIZE = 64


class Outbox(Generic[T]):
    """A bounded queue of items handed to ``handle`` by a writer thread (see the module docstring)."""

    def __init__(self, handle: Callable[[T], None], size: int = OUTBOX_SIZE, name: str = "outbox",
                 superseded: Callable[[T], bool] = lambda item: True) -> None:
        """
        :param handle: called in the writer thread for each item, in order; may block; its exceptions are
            logged and counted in :attr:`errors`.
        :param superseded: True for an item that a newer one makes worthless (dropped first when full).
        """
        if size < 1:
            raise ValueError(f"an outbox holds at least one item, got size {size}")
        self.handle = handle
        self.size = size
        self.superseded = superseded
        self.dropped = 0
        """Items dropped because the queue was full."""
        self.handled = 0
        self.errors = 0
        self._items: deque[T] = deque()
        self._cond = threading.Condition()
        self._busy = False
        self._closing = False
        self._thread = threading.Thread(target=self._main, name=name, daemon=True)
        self._thread.start()

    def offer(self, item: T) -> bool:
        """Queue ``item`` without waiting; False when the outbox is closed (the item is not taken)."""
        with self._cond:
            if self._closing:
                return False
            if len(self._items) >= self.size:
                self._drop_one()
            self._items.append(item)
            self._cond.notify_all()
        return True

    def _drop_one(self) -> None:
        victim = next((i for i, it in enumerate(self._items) if self.superseded(it)), 0)
        del self._items[victim]
        self.dropped += 1
        if self.dropped in (1, 10, 100) or self.dropped % 1000 == 0:
            log.warning("%s: queue full (%d items; is the bus or the disk stalled?): %d item(s) dropped so far",
                        self._thread.name, self.size, self.dropped)

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)

    def _main(self) -> None:
        while True:
            with self._cond:
                while not self._items and not self._closing:
                    self._cond.wait()
                if not self._items:
                    return
                item = self._items.popleft()
                self._busy = True
            try:
                self.handle(item)
            except Exception:  # noqa: BLE001 - one bad item must not stop the writer
                self.errors += 1
                log.exception("%s: handling a queued item failed", self._thread.name)
            with self._cond:
                self._busy = False
                self.handled += 1
                self._cond.notify_all()

    def drain(self, timeout_s: float) -> bool:
        """Wait (at most ``timeout_s`` s) until every queued item has been handled; True if so."""
        end = time.monotonic() + timeout_s
        with self._cond:
            while self._items or self._busy:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return True

    def close(self, timeout_s: float = 1.0) -> None:
        """Take no more items; hand on what is queued for at most ``timeout_s`` s, then leave the rest (the
        writer is a daemon thread, so a put blocked for good does not keep the process alive)."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)
        with self._cond:
            left = len(self._items)
        if left:
            log.warning("%s: %d queued item(s) not handed on at close", self._thread.name, left)


def _is_posture(msg: Message) -> bool:
    return msg.kind in ("posture", "telemetry")


class QueuedPublisher:
    """A team-bus endpoint whose :meth:`publish` never waits: messages go out through an :class:`Outbox`
    (postures and telemetry are what a full queue drops first); every other attribute is the endpoint's own."""

    def __init__(self, bus, size: int = OUTBOX_SIZE, name: str = "bus") -> None:
        self.bus = bus
        self.outbox: Outbox[Message] = Outbox(bus.publish, size, f"publish {name}", _is_posture)

    def publish(self, msg: Message) -> None:
        """Queue ``msg`` for the bus (an invalid message is logged by the writer, not raised here)."""
        self.outbox.offer(msg)

    def close_outbox(self, timeout_s: float = 1.0) -> None:
        """Hand on the queued messages (at most ``timeout_s`` s) and stop the writer; the endpoint itself
        stays open (its owner closes it)."""
        self.outbox.close(timeout_s)

    def __getattr__(self, name: str):
        return getattr(self.bus, name)


class _DroppingQueueHandler(logging.handlers.QueueHandler):
    """Puts records on a bounded queue; a full queue drops the record (counted) instead of blocking."""

    def __init__(self, q: "queue.Queue") -> None:
        super().__init__(q)
        self.dropped = 0

    def enqueue(self, record: logging.LogRecord) -> None:
        try:
            self.queue.put_nowait(record)
        except queue.Full:
            self.dropped += 1


class _Listener(logging.handlers.QueueListener):
    """A queue listener whose ``stop`` waits at most ``timeout_s`` for a full queue or a stuck handler."""

    def stop(self, timeout_s: float = 5.0) -> None:
        try:
            self.queue.put(self._sentinel, timeout=timeout_s)
        except queue.Full:      # a handler stuck for good: leave its (daemon) thread
            return
        self._thread.join(timeout_s)
        self._thread = None


@contextmanager
def logging_without_blocking(handler: logging.Handler, level: int, size: int = 10_000) -> Iterator[None]:
    """Within the block, the root logger's records go through a bounded queue to ``handler`` in a listener
    thread, so that logging from a control cycle never waits for a stalled terminal or disk (records beyond
    ``size`` waiting are dropped). On exit what is queued is written and the root logger is as it was."""
    q: queue.Queue = queue.Queue(size)
    root = logging.getLogger()
    saved, saved_level = root.handlers[:], root.level
    root.handlers[:] = [_DroppingQueueHandler(q)]
    root.setLevel(level)
    listener = _Listener(q, handler, respect_handler_level=True)
    listener.start()
    try:
        yield
    finally:
        listener.stop()
        root.handlers[:] = saved
        root.setLevel(saved_level)
