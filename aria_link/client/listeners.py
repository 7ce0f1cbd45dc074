"""The application's callbacks: SIP listeners (called from the reader thread) and link listeners (called,
without any client lock held, from the keeper thread or the thread that closes)."""
from __future__ import annotations

import logging
import threading
from collections import deque
from typing import Callable

from .state import LinkState, RobotState

log = logging.getLogger(__name__)

SipListener = Callable[[RobotState], None]
LinkListener = Callable[[LinkState, str], None]


class SipListeners:
    """Copy-on-write list of ``fn(state)``; a failing listener is logged once (then at debug level)."""

    def __init__(self, owner: str, on_error: Callable[[], None] | None = None) -> None:
        self.owner = owner
        self._fns: tuple[SipListener, ...] = ()
        self._lock = threading.Lock()
        self._failed: set[int] = set()
        self._on_error = on_error

    def add(self, fn: SipListener) -> None:
        if not callable(fn):
            raise ValueError(f"listener must be callable, got {fn!r}")
        with self._lock:
            self._fns = self._fns + (fn,)

    def remove(self, fn: SipListener) -> None:
        with self._lock:
            self._fns = tuple(f for f in self._fns if f is not fn)

    def call(self, state: RobotState) -> None:
        for fn in self._fns:
            try:
                fn(state)
            except Exception:  # noqa: BLE001 - a listener must not kill the reader
                if self._on_error is not None:
                    self._on_error()
                if id(fn) in self._failed:
                    log.debug("%s: SIP listener %r failed again", self.owner, fn, exc_info=True)
                else:
                    self._failed.add(id(fn))
                    log.exception("%s: SIP listener %r failed (further failures of it are logged at debug level)",
                                  self.owner, fn)


class LinkEvents:
    """Link-state changes queued where they happen and delivered later by :meth:`dispatch`."""

    def __init__(self, owner: str) -> None:
        self.owner = owner
        self._fns: tuple[LinkListener, ...] = ()
        self._lock = threading.Lock()
        self._queue: deque[tuple[LinkState, str]] = deque()
        self._dispatching = threading.Lock()

    def add(self, fn: LinkListener) -> None:
        if not callable(fn):
            raise ValueError(f"link listener must be callable, got {fn!r}")
        with self._lock:
            self._fns = self._fns + (fn,)

    def remove(self, fn: LinkListener) -> None:
        with self._lock:
            self._fns = tuple(f for f in self._fns if f is not fn)

    def post(self, state: LinkState, reason: str) -> None:
        self._queue.append((state, reason))

    def clear(self) -> None:
        self._queue.clear()

    def dispatch(self) -> None:
        """Deliver queued changes in order (call without holding any client lock)."""
        with self._dispatching:
            while self._queue:
                state, reason = self._queue.popleft()
                for fn in self._fns:
                    try:
                        fn(state, reason)
                    except Exception:  # noqa: BLE001 - a listener must not kill the keeper
                        log.exception("%s: link listener %r failed", self.owner, fn)
