"""Run logs: one CSV file per run, one row per robot per control cycle, flushed every second, fsynced often.

Columns (SI units; empty where a value does not apply, e.g. errors for the leader)::

    t            schedule time of the sample (s)
    robot        robot id
    role         leader | follower
    state        agent state (running, holding, ...)
    x, y, theta  the agent's pose estimate (m, m, rad)
    x_true, y_true, theta_true   the emulator's true pose (m, m, rad; empty on real robots)
    v, w         measured velocities from the SIP (m/s, rad/s)
    v_cmd, w_cmd the command sent (m/s, rad/s)
    e_x, e_y, e_theta            tracking error (m, m, rad; followers)
    k_x, k_theta, k_y            gains used (1/s, 1/s, 1/m²)
    x_d, y_d, theta_d, v_d, w_d  desired posture and motion (m, m, rad, m/s, rad/s)
    decision_time_s              time of the gain decision (s)
    latency_s                    wall time from the serial read returning the SIP's last byte to the command
                                 written to the port (s)
    reason                       why the robot holds or stopped (text)

Rows are written by the log's own writer thread (:meth:`RunLog.write` only queues them, so a control cycle
never waits for the disk; when the queue is full the oldest row is dropped and counted in
:attr:`RunLog.dropped`). A timer flushes the file every second (``flush_every_s``), rows or not, so after a
crash, even SIGKILL, at most the last second is missing; it also fsyncs it every few seconds
(``fsync_every_s``) and on close, so an onboard PC losing power keeps all but the last seconds.
:func:`read_run_csv` reads a log back (for plots, metrics and tests).
"""
from __future__ import annotations

import csv
import logging
import math
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np

from .outbox import Outbox

log = logging.getLogger(__name__)

COLUMNS = ("t", "robot", "role", "state", "x", "y", "theta", "x_true", "y_true", "theta_true", "v", "w",
           "v_cmd", "w_cmd", "e_x", "e_y", "e_theta", "k_x", "k_theta", "k_y", "x_d", "y_d", "theta_d", "v_d",
           "w_d", "decision_time_s", "latency_s", "reason")
TEXT_COLUMNS = frozenset({"robot", "role", "state", "reason"})
"""The columns that hold text (the others are numbers, empty where they do not apply)."""
_TEXT = TEXT_COLUMNS
#: Longest time (wall clock, s) a written row may wait before it reaches the operating system.
FLUSH_EVERY_S = 1.0
#: Longest time (s) between two fsyncs of a log (the file on the disk itself, not only in the OS's cache).
FSYNC_EVERY_S = 5.0
#: Rows a log's queue holds (about 30 s of three robots at 10 Hz).
QUEUE_ROWS = 1000


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if not math.isfinite(v) else f"{v:.6g}"
    return str(v)


def csv_fields(row: Mapping[str, object]) -> list[str]:
    """A row's fields as the log writes them (column order; missing, NaN and infinite values empty)."""
    return [_fmt(row.get(c)) for c in COLUMNS]


class RunLog:
    """A CSV run log (thread-safe: every agent of a run may write its rows; see the module docstring)."""

    def __init__(self, path: str | Path, flush_every_s: float = FLUSH_EVERY_S, fsync_every_s: float = FSYNC_EVERY_S,
                 queue_rows: int = QUEUE_ROWS) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "w", newline="", encoding="utf-8")
        self._w = csv.writer(self._f)
        self._w.writerow(COLUMNS)
        self._f.flush()
        self._lock = threading.Lock()
        self.flush_every_s = flush_every_s
        self.fsync_every_s = fsync_every_s
        self.rows = 0
        """Rows written to the file so far."""
        self.fsyncs = 0
        self._rows = Outbox(self._write_row, queue_rows, f"run log {self.path.name}")
        self._stop = threading.Event()
        self._timer = threading.Thread(target=self._timer_main, name=f"run log timer {self.path.name}", daemon=True)
        self._timer.start()

    @property
    def dropped(self) -> int:
        """Rows dropped because the queue was full (the disk did not keep up)."""
        return self._rows.dropped

    def write(self, row: Mapping[str, object]) -> None:
        """Queue one row (missing columns are left empty); never waits for the disk."""
        self._rows.offer(dict(row))

    def _write_row(self, row: Mapping[str, object]) -> None:
        line = csv_fields(row)
        with self._lock:
            if not self._f.closed:
                self._w.writerow(line)
                self.rows += 1

    def _timer_main(self) -> None:
        """Flush every ``flush_every_s`` and fsync every ``fsync_every_s`` (monotonic time), until close."""
        next_sync = time.monotonic() + self.fsync_every_s
        while not self._stop.wait(self.flush_every_s):
            self.flush(sync=time.monotonic() >= next_sync)
            if time.monotonic() >= next_sync:
                next_sync = time.monotonic() + self.fsync_every_s

    def flush(self, sync: bool = False) -> None:
        """Hand what was written to the operating system; with ``sync`` also to the disk (fsync)."""
        with self._lock:
            if self._f.closed:
                return
            self._f.flush()
            if sync:
                try:
                    os.fsync(self._f.fileno())
                    self.fsyncs += 1
                except OSError as exc:          # e.g. a file system without fsync: flushing is all there is
                    log.warning("run log %s: fsync failed: %s", self.path, exc)

    def close(self) -> None:
        """Write the queued rows (at most 5 s), flush, fsync and close (idempotent)."""
        self._rows.close(5.0)
        self._stop.set()
        if self._timer is not threading.current_thread():
            self._timer.join(5.0)
        self.flush(sync=True)
        with self._lock:
            if not self._f.closed:
                self._f.close()

    def __enter__(self) -> "RunLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass
class RobotTrack:
    """One robot's rows of a run log as arrays (column name -> array; text columns as lists)."""

    robot: str
    role: str
    columns: dict[str, np.ndarray]

    def __getitem__(self, key: str) -> np.ndarray:
        return self.columns[key]

    @property
    def t(self) -> np.ndarray:
        return self.columns["t"]


def read_run_csv(path: str | Path) -> dict[str, RobotTrack]:
    """Read a run log into one :class:`RobotTrack` per robot (rows in file order)."""
    rows: dict[str, list[dict[str, str]]] = {}
    with open(path, newline="", encoding="utf-8") as f:
        for r in csv.DictReader(f):
            rows.setdefault(r["robot"], []).append(r)
    out = {}
    for robot, rs in rows.items():
        cols: dict[str, np.ndarray] = {}
        for c in COLUMNS:
            if c in _TEXT:
                cols[c] = np.array([r[c] for r in rs], dtype=object)
            else:
                cols[c] = np.array([float(r[c]) if r[c] != "" else np.nan for r in rs])
        out[robot] = RobotTrack(robot, rs[0]["role"], cols)
    return out
