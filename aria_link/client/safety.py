"""Every way out stops the robot: a registry of open clients closed at exit, and SIGTERM/SIGHUP turned
into a normal exit.

* ``with Robot.connect(...)`` closes on normal exit, on exceptions and on Ctrl-C (KeyboardInterrupt).
* :func:`install_signal_handlers` makes SIGTERM and SIGHUP raise SystemExit in the main thread (only
  where the program left them at their default), so the same ``with`` blocks and ``finally`` clauses run.
* An ``atexit`` hook closes every client still open when the interpreter exits.
* SIGKILL cannot be caught: then the robot's own watchdog stops it (the heartbeat stops with the process).
"""
from __future__ import annotations

import atexit
import logging
import signal
import threading
import weakref
from typing import Protocol

log = logging.getLogger(__name__)


class _Closable(Protocol):
    def close(self) -> None: ...


_open: "weakref.WeakSet[_Closable]" = weakref.WeakSet()
_lock = threading.Lock()
_installed: set[int] = set()


def register(client: _Closable) -> None:
    """Remember an open client so that interpreter exit closes it."""
    with _lock:
        _open.add(client)


def unregister(client: _Closable) -> None:
    with _lock:
        _open.discard(client)


def close_all() -> None:
    """Close every registered client (errors are logged, never raised)."""
    with _lock:
        clients = list(_open)
    for client in clients:
        try:
            client.close()
        except Exception:  # noqa: BLE001 - at exit, keep closing the others
            log.exception("closing %r at exit failed", client)


atexit.register(close_all)


def exit_on_signal(signum: int, frame: object) -> None:
    """The handler :func:`install_signal_handlers` installs: log the signal, then exit with 128 + its number
    (the exit closes every open client, which stops its robot). A program's own handling may replace it."""
    name = signal.Signals(signum).name
    log.warning("%s received: stopping the robot(s) and exiting", name)
    raise SystemExit(128 + signum)


def install_signal_handlers() -> bool:
    """Turn SIGTERM and SIGHUP into SystemExit, if called from the main thread and the program has not
    set its own handlers. Returns True if a handler is (now) in place."""
    if threading.current_thread() is not threading.main_thread():
        return False
    ok = False
    for sig in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)):
        if sig is None:
            continue
        with _lock:
            if sig in _installed:
                ok = True
                continue
            try:
                current = signal.getsignal(sig)
            except (ValueError, OSError):
                continue
            if current in (signal.SIG_DFL, None):
                try:
                    signal.signal(sig, exit_on_signal)
                except (ValueError, OSError):
                    continue
                _installed.add(sig)
                ok = True
    return ok
