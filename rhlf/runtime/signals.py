"""Signals that end a run holding robots: SIGINT, SIGTERM, SIGHUP and SIGQUIT stop every robot before the exit.

:func:`stop_signals` (a context manager) makes each of :data:`HOLD_SIGNALS` raise :class:`Interrupted` (a
``KeyboardInterrupt`` carrying ``signum``) in the main thread, once: a second signal while the robots are being
stopped is ignored, so the ``finally`` clauses that stop them run to the end, and the first one, when it arrives
while they run, waits for their end: code that stops robots runs inside :func:`signals_deferred`, where a
signal is noted and raised when the block ends. A run's code therefore treats
every one of these signals as Ctrl-C, and its caller exits with :func:`exit_status` (``128 + signum``: 130 for
SIGINT, 143 for SIGTERM, 129 for SIGHUP, 131 for SIGQUIT). A signal the program ignores (``nohup`` ignores
SIGHUP) or handles itself is left as it is; off the main thread nothing is installed.
"""
from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Iterator

from aria_link.client.safety import exit_on_signal

#: Signals that stop a program holding robots (those present on this platform).
HOLD_SIGNALS: tuple[int, ...] = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT")
                                      if hasattr(signal, n))


class Interrupted(KeyboardInterrupt):
    """A signal arrived; ``signum`` is its number."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


_deferring = 0
"""Depth of :func:`signals_deferred` blocks open in the main thread."""
_pending: list[int] = []
"""A signal noted inside such a block, to be raised at its end."""


class SignalWatch:
    """What :func:`stop_signals` yields: ``signum`` of the first signal received (None: none yet)."""

    def __init__(self) -> None:
        self.signum: int | None = None

    @property
    def name(self) -> str | None:
        """The signal's name (``SIGTERM``), None before one arrived."""
        return signal.Signals(self.signum).name if self.signum is not None else None

    def _handler(self, signum: int, frame: object) -> None:  # noqa: ARG002
        if self.signum is not None:
            return          # already stopping: let the clean-up finish
        self.signum = signum
        if _deferring:
            _pending.append(signum)
            return
        raise Interrupted(signum)


@contextmanager
def signals_deferred() -> Iterator[None]:
    """Run the block (code that stops robots) to its end even if a signal arrives: in the main thread, a
    signal of :func:`stop_signals` arriving inside is raised as :class:`Interrupted` when the outermost block
    ends (unless an exception is already on its way out). Elsewhere (signals reach the main thread only) the
    block just runs."""
    global _deferring
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    _deferring += 1
    failed = False
    try:
        yield
    except BaseException:
        failed = True
        raise
    finally:
        _deferring -= 1
        if not _deferring and _pending:
            signum = _pending.pop()
            _pending.clear()
            if not failed:
                raise Interrupted(signum)


def _ours_to_take(handler: object) -> bool:
    """A disposition we may replace: the default, Python's Ctrl-C handler or the robot client's exit on a
    signal (installed by an earlier connect; not an ignored signal, not a handler of the program's own, not
    that of an enclosing :func:`stop_signals`, which raises the same)."""
    return handler in (signal.SIG_DFL, signal.default_int_handler, None, exit_on_signal)


@contextmanager
def stop_signals(signals: tuple[int, ...] = HOLD_SIGNALS) -> Iterator[SignalWatch]:
    """Within the block, each of ``signals`` raises :class:`Interrupted` once (see the module docstring);
    the previous handlers are restored afterwards."""
    watch = SignalWatch()
    old: dict[int, object] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in signals:
            current = signal.getsignal(sig)
            if _ours_to_take(current):
                old[sig] = current
                signal.signal(sig, watch._handler)
    try:
        yield watch
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler if handler is not None else signal.SIG_DFL)


def signal_of(exc: BaseException) -> int:
    """The signal number behind an interruption (a plain KeyboardInterrupt is Ctrl-C: SIGINT)."""
    return getattr(exc, "signum", signal.SIGINT)


def exit_status(signum: int) -> int:
    """The exit status of a program ended by signal ``signum``: 128 + its number."""
    return 128 + signum


__all__ = ["HOLD_SIGNALS", "Interrupted", "SignalWatch", "exit_status", "signal_of", "signals_deferred",
           "stop_signals"]
