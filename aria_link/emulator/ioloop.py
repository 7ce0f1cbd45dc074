"""The emulator's I/O thread: waits on the endpoints' file descriptors and, in real time, runs the world.

One thread serves every pseudo-terminal and socket of an emulator (``selectors``), so three robots
cost one mostly sleeping thread. ``tick()`` (optional) is called on every wake-up and returns the
seconds until it next needs to run; :meth:`IoLoop.wake` cuts a wait short when that time moves
earlier (a command arrived from another thread).
"""
from __future__ import annotations

import os
import selectors
import threading
from typing import Callable, Optional

#: Longest wait without a wake-up (s); bounds how late a missed notification can be noticed.
MAX_WAIT_S = 0.25


class IoLoop:
    """A selector thread: ``register(fileobj, callback)``; ``start()``; ``stop()`` joins it."""

    def __init__(self, tick: Optional[Callable[[], float]] = None, name: str = "aria-emulator-io") -> None:
        self._sel = selectors.DefaultSelector()
        self._tick = tick
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._sel.register(self._wake_r, selectors.EVENT_READ, self._drain_wake)
        self._running = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.error: BaseException | None = None

    def register(self, fileobj, callback: Callable[[], None]) -> None:
        """Call ``callback()`` (in the loop thread) whenever ``fileobj`` is readable."""
        self._sel.register(fileobj, selectors.EVENT_READ, callback)
        self.wake()

    def unregister(self, fileobj) -> None:
        try:
            self._sel.unregister(fileobj)
        except (KeyError, ValueError, OSError):
            pass

    def wake(self) -> None:
        try:
            os.write(self._wake_w, b"\0")
        except (BlockingIOError, OSError):
            pass

    def _drain_wake(self) -> None:
        try:
            while os.read(self._wake_r, 512):
                pass
        except (BlockingIOError, OSError):
            pass

    def start(self) -> None:
        self._running = True
        self._thread.start()

    def stop(self) -> None:
        """Stop the thread and wait for it (idempotent)."""
        self._running = False
        self.wake()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(5.0)
        try:
            self._sel.close()
        finally:
            for fd in (self._wake_r, self._wake_w):
                try:
                    os.close(fd)
                except OSError:
                    pass
            self._wake_r = self._wake_w = -1

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def _run(self) -> None:
        try:
            while self._running:
                timeout = MAX_WAIT_S
                if self._tick is not None:
                    timeout = max(0.0, min(MAX_WAIT_S, self._tick()))
                try:
                    events = self._sel.select(timeout)
                except (OSError, ValueError):
                    if not self._running:
                        break
                    raise
                for key, _ in events:
                    if not self._running:
                        break
                    try:
                        key.data()
                    except OSError:
                        self.unregister(key.fileobj)
        except BaseException as exc:  # keep the failure for the owner instead of dying silently
            self.error = exc
            raise
