"""The team bus: one interface, an in-process backend (here) and a Zenoh backend (:mod:`rhlf.runtime.zenoh_bus`).

Every message travels as the bytes of :class:`~rhlf.runtime.messages.Codec` under the key of the robot it is
about or addressed to, or a team-wide key (:mod:`rhlf.runtime.bus_keys`); each endpoint receives only the
keys of its *interest* (key expressions, default everything), so an agent hears its leaders and what is
addressed to it, not the whole team. A receiver decodes and validates each message before any callback sees it; a malformed, unknown-version or
forged message is counted, logged with its reason (once per distinct reason and then every 100th) and dropped.
An exception in a callback is logged, never propagated into the bus's delivery thread.

Use::

    hub = InProcessHub()                   # one per team, for single-machine runs and tests
    bus = InProcessBus(hub)                # one per agent or server (interest: every key)
    bus.set_interest(agent_interest("R2", ["R1"]))   # or only what robot R2 needs
    bus.subscribe("posture", on_posture)   # callback(Message)
    bus.publish(Message("posture", "R1", seq, t, body))

:class:`InProcessHub` delivers synchronously in the publisher's thread, to the endpoints interested in the key
(as a Zenoh router forwards only to matching subscribers), in subscription order, so a
virtual-clock run is deterministic; it decodes each message once for all endpoints with the same team key, so
their callbacks share one :class:`Message` and must not modify its body. It also carries the faults the tests
need: ``hub.drop`` takes a predicate ``(key, data) -> bool`` that silently loses matching messages (e.g. one
robot's postures).
"""
from __future__ import annotations

import logging
import re
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable

from .bus_keys import EVERYTHING, key_of, matches, message_key
from .messages import KINDS, Codec, Message, MessageError

log = logging.getLogger(__name__)

Callback = Callable[[Message], None]


_NUMBER = re.compile(r"(?<![A-Za-z_\d.])[-+]?\d+(?:\.\d+)?")   # a number, not part of a name such as R2


@dataclass
class BusStats:
    """Counters of one bus endpoint."""

    published: int = 0
    received: int = 0
    bytes_received: int = 0
    """Bytes of every message that reached this endpoint (valid or not)."""
    rejected: int = 0
    callback_errors: int = 0
    reasons: dict[str, int] = field(default_factory=dict)
    """Rejections by reason: the first 60 characters of the reason with its numbers as ``#`` (a stamp's skew or
    a sequence number differs from message to message; the reason does not)."""


class TeamBus:
    """Common part of every backend: encoding, validation, dispatch by kind, statistics.

    Subclasses implement :meth:`_put` (send bytes under a key), :meth:`_interest_changed` (receive only the
    keys of :attr:`interest`) and call :meth:`_deliver` for every received sample. ``prefix`` separates teams
    sharing one network.
    """

    def __init__(self, prefix: str = "rhlf/team", codec: Codec | None = None) -> None:
        self.prefix = prefix.rstrip("/")
        self.codec = codec or Codec()
        self.stats = BusStats()
        self._subs: dict[str | None, list[Callback]] = {}
        self._lock = threading.Lock()
        self.closed = False
        self.opened_s = time.monotonic()
        """When the endpoint was made (``time.monotonic()``, s): the start of its statistics."""
        self.interest: tuple[str, ...] = EVERYTHING
        """The key expressions (relative to the prefix, :mod:`rhlf.runtime.bus_keys`) this endpoint receives."""

    def set_interest(self, expressions: Iterable[str]) -> None:
        """Receive only messages whose key matches one of ``expressions`` (relative to the prefix; Zenoh's
        ``*`` and ``**``), from now on; the subscriptions by kind stay."""
        expressions = tuple(dict.fromkeys(expressions))
        if not expressions:
            raise ValueError("an interest needs at least one key expression")
        if expressions != self.interest:
            self.interest = expressions
            self._interest_changed()

    def _interest_changed(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    # ------------------------------------------------------------------ sending
    def publish(self, msg: Message) -> None:
        """Encode, validate and send a message (raises MessageError for an invalid outgoing one)."""
        if self.closed:
            return
        data = self.codec.encode(msg)
        self.stats.published += 1
        self._put(key_of(self.prefix, msg), data)

    def publish_raw(self, kind: str, sender: str, data: bytes, to: str | None = None) -> None:
        """Send bytes as they are under the key of a ``kind`` message from ``sender`` addressed ``to`` a robot
        (None: the team) (for tests of the receivers' validation)."""
        self._put(message_key(self.prefix, kind, sender, to), bytes(data))

    def _put(self, key: str, data: bytes) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    # ------------------------------------------------------------------ receiving
    def subscribe(self, kind: str | None, callback: Callback) -> None:
        """Call ``callback(message)`` for every valid message of ``kind`` (None: every kind)."""
        if kind is not None and kind not in KINDS:
            raise ValueError(f"unknown message kind {kind!r}; known: {KINDS}")
        with self._lock:
            self._subs.setdefault(kind, []).append(callback)

    def _deliver(self, key: str, data: bytes) -> None:
        if not self.closed:
            self.stats.bytes_received += len(data)
            self._dispatch(key, self._decoded(key, data))

    def _decoded(self, key: str, data: bytes) -> Message | MessageError:
        """The valid message under ``key``, or the reason it is not one."""
        try:
            msg = self.codec.decode(data)
            expected = key_of(self.prefix, msg)
            if key != expected:
                raise MessageError(f"{msg.kind} message from {msg.sender!r} arrived under key {key!r}, "
                                   f"expected {expected!r}")
        except MessageError as exc:
            return exc
        return msg

    def _dispatch(self, key: str, msg: Message | MessageError) -> None:
        """Hand a decoded message to its subscribers (or count and log why it was refused)."""
        if self.closed:
            return
        if isinstance(msg, MessageError):
            self._reject(key, str(msg))
            return
        self.stats.received += 1
        with self._lock:
            callbacks = list(self._subs.get(msg.kind, ())) + list(self._subs.get(None, ()))
        for cb in callbacks:
            try:
                cb(msg)
            except Exception:  # noqa: BLE001 - a bad handler must not kill the bus thread
                self.stats.callback_errors += 1
                log.exception("team bus: handler %r failed on a %s message from %s", cb, msg.kind, msg.sender)

    def reject(self, key: str, reason: str) -> None:
        """Count and log a message a receiver refused after decoding (e.g. not from the group server)."""
        self._reject(key, reason)

    def _reject(self, key: str, reason: str) -> None:
        self.stats.rejected += 1
        short = _NUMBER.sub("#", reason)[:60]
        n = self.stats.reasons.get(short, 0) + 1
        self.stats.reasons[short] = n
        if n == 1 or n % 100 == 0:
            log.warning("team bus: rejected message on %s (%d so far for this reason): %s", key, n, reason)

    def close(self) -> None:
        """Stop sending and delivering."""
        self.closed = True

    def __enter__(self) -> "TeamBus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class InProcessHub:
    """The shared medium of :class:`InProcessBus` endpoints (one per team in one process)."""

    def __init__(self) -> None:
        self._endpoints: list[InProcessBus] = []
        self._lock = threading.Lock()
        self.drop: Callable[[str, bytes], bool] | None = None
        self.dropped = 0

    def attach(self, bus: "InProcessBus") -> None:
        with self._lock:
            self._endpoints.append(bus)

    def detach(self, bus: "InProcessBus") -> None:
        with self._lock:
            if bus in self._endpoints:
                self._endpoints.remove(bus)

    def send(self, key: str, data: bytes, prefix: str) -> None:
        """Deliver to every endpoint of the same prefix (the sender included, as Zenoh does)."""
        drop = self.drop
        if drop is not None and drop(key, data):
            self.dropped += 1
            return
        with self._lock:
            targets = [b for b in self._endpoints if b.prefix == prefix and b.wants(key)]
        decoded: dict = {}          # one decode per kind of codec (team key): the endpoints share the message
        for b in targets:
            codec = (type(b.codec), b.codec.key)
            if codec not in decoded:
                decoded[codec] = b._decoded(key, data)
            b.stats.bytes_received += len(data)
            b._dispatch(key, decoded[codec])


class InProcessBus(TeamBus):
    """A bus endpoint on an :class:`InProcessHub`: synchronous, in-order, deterministic delivery."""

    def __init__(self, hub: InProcessHub, prefix: str = "rhlf/team", codec: Codec | None = None) -> None:
        super().__init__(prefix, codec)
        self.hub = hub
        self._matching: tuple[tuple[str, ...], dict[str, bool]] = (self.interest, {})
        hub.attach(self)

    def wants(self, key: str) -> bool:
        """True when ``key`` (with the prefix) matches this endpoint's interest (answers are remembered)."""
        interest, known = self._matching        # one read: an interest changed meanwhile brings its own memory
        hit = known.get(key)
        if hit is None:
            rel = key[len(self.prefix) + 1:]
            hit = known[key] = any(matches(e, rel) for e in interest)
        return hit

    def _interest_changed(self) -> None:
        self._matching = (self.interest, {})

    def _put(self, key: str, data: bytes) -> None:
        self.hub.send(key, data, self.prefix)

    def close(self) -> None:
        super().close()
        self.hub.detach(self)
