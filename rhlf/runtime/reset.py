"""``rhlf reset``: every robot back to its scenario start pose between trials, one at a time, slowly.

The plan (:mod:`rhlf.runtime.reset_plan`) gives each robot its straight moves; :class:`ResetDriver` drives
them on the robots' own SIPs, in each client's reader thread as the agents do: the robot whose turn it is
follows its path (:class:`PathFollower`: turn on the spot towards the next point, drive straight to it,
at the end turn to the start heading, slowing down within its braking distance), every other robot is
commanded zero. Each pose comes from the robot's :class:`~rhlf.estimation.estimator.PoseEstimator`: the
camera's fixes correct it when a camera is configured, else it runs on odometry from the pose the robot was
known to be at (the last run's log).

Stop guarantees, as in a run: every exit of :meth:`ResetDriver.run` (done, an exception, a signal raised as
KeyboardInterrupt, a lost link, a robot not there within ``move_timeout_s``) commands every robot zero; the
caller closes the clients (zero velocity, motors off, CLOSE), and the clients' command timeout and the
firmware's watchdog stop a robot whose program dies.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Callable, Mapping

from aria_link.client.state import LinkState

from rhlf.control.geometry import Pose, wrap_angle
from rhlf.control.law import Limits
from rhlf.estimation.estimator import PoseEstimator

from .reset_plan import RobotPath

__all__ = ["PathFollower", "ResetDriver", "ResetFailed", "ResetSettings"]

log = logging.getLogger(__name__)


class ResetFailed(RuntimeError):
    """The reset stopped before every robot was back (the message says which robot and why)."""


@dataclass(frozen=True)
class ResetSettings:
    """How slowly and how exactly (m/s, rad/s, m, rad, s)."""

    v_mps: float = 0.15
    w_radps: float = math.radians(30.0)
    tol_m: float = 0.02
    """A robot is at its start position within this."""
    tol_rad: float = math.radians(2.0)
    """... and at its start heading within this."""
    via_tol_m: float = 0.05
    """A detour point is passed within this."""
    margin_m: float = 0.1
    """Clearance (m) kept between the moving robot's body and the others'."""
    move_timeout_s: float = 120.0
    """One robot's whole path must be done within this (its clock)."""


class PathFollower:
    """The commands (m/s, rad/s) that take one robot along its :class:`RobotPath`, pose by pose (no I/O)."""

    def __init__(self, path: RobotPath, settings: ResetSettings, limits: Limits) -> None:
        self.path = path
        self.s = settings
        self.limits = limits
        self._i = 0
        self._phase = "turn" if path.points else "final"

    @property
    def done(self) -> bool:
        return self._phase == "done"

    def _w(self, err: float) -> float:
        """Turn rate towards a heading error (rad): slow, and slower within the braking angle."""
        a = abs(err)
        w = min(self.s.w_radps, self.limits.w_max, 0.8 * math.sqrt(2.0 * self.limits.alpha_max * a), 2.0 * a)
        return math.copysign(max(w, math.radians(2.0)), err)

    def command(self, pose: Pose) -> tuple[float, float]:
        """The command at ``pose`` (world, m and rad); (0, 0) once :attr:`done`."""
        s = self.s
        while True:
            if self._phase == "done":
                return 0.0, 0.0
            if self._phase == "final":
                err = wrap_angle(self.path.heading - pose.theta)
                if abs(err) <= s.tol_rad:
                    self._phase = "done"
                    continue
                return 0.0, self._w(err)
            px, py = self.path.points[self._i]
            last = self._i == len(self.path.points) - 1
            d = math.hypot(px - pose.x, py - pose.y)
            ahead = (px - pose.x) * math.cos(pose.theta) + (py - pose.y) * math.sin(pose.theta)
            if d <= (s.tol_m if last else s.via_tol_m) or (self._phase == "drive" and ahead <= 0.0):
                self._i += 1
                self._phase = "final" if last else "turn"
                continue
            err = wrap_angle(math.atan2(py - pose.y, px - pose.x) - pose.theta)
            if self._phase == "turn" or abs(err) > math.radians(20.0):
                if abs(err) <= s.tol_rad:
                    self._phase = "drive"
                    continue
                self._phase = "turn"
                return 0.0, self._w(err)
            v = min(s.v_mps, self.limits.v_max, 0.8 * math.sqrt(2.0 * self.limits.a_max * ahead), 2.0 * ahead)
            return max(v, 0.01), max(min(2.0 * err, s.w_radps / 2), -s.w_radps / 2)


class ResetDriver:
    """Drives a reset plan on connected clients (see the module docstring).

    :param robots: robot name -> a connected :class:`aria_link.client.robot.Robot` (the caller closes them).
    :param estimators: robot name -> its pose estimator, initialised (camera fix or known pose) or to be
        initialised by the camera's fixes (:meth:`add_fix`).
    :param limits: robot name -> its limits (m/s, rad/s, m/s², rad/s²).
    :param advance: in virtual time, called while waiting to move the emulator one SIP cycle on (real time: None).
    """

    def __init__(self, robots: Mapping[str, object], estimators: Mapping[str, PoseEstimator],
                 limits: Mapping[str, Limits], settings: ResetSettings | None = None,
                 advance: Callable[[], None] | None = None) -> None:
        self.robots = dict(robots)
        self.estimators = dict(estimators)
        self.limits = dict(limits)
        self.s = settings or ResetSettings()
        self.advance = advance
        self.cycles = {n: 0 for n in self.robots}
        self.error: str | None = None
        self._active: tuple[str, PathFollower] | None = None
        self._cond = threading.Condition()
        for n, r in self.robots.items():
            r.add_listener(lambda st, n=n: self._on_sip(n, st))
            r.add_link_listener(lambda state, why, n=n: self._on_link(n, state, why))

    # ------------------------------------------------------------------ the robots' threads
    def pose(self, name: str) -> Pose | None:
        """The robot's current estimate (world, m and rad), None before it is initialised."""
        est = self.estimators[name].estimate()
        return None if est is None else Pose(est.x_m, est.y_m, est.theta_rad)

    def _on_sip(self, name: str, st) -> None:
        try:
            if st.pose is not None:
                self.estimators[name].add_odometry(st.t, *st.pose)
            active = self._active
            v, w = 0.0, 0.0
            if active is not None and active[0] == name and self.error is None:
                pose = self.pose(name)
                if pose is not None:
                    v, w = active[1].command(pose)
            self.robots[name].set_velocity(v, w)
        except Exception as exc:  # noqa: BLE001 - any failure stops the reset (and the robots)
            self._fail(f"{name}: control cycle failed: {exc!r}")
        with self._cond:
            self.cycles[name] += 1
            self._cond.notify_all()

    def _on_link(self, name: str, state, why: str) -> None:
        if state is LinkState.LOST or (state is LinkState.CLOSED and self._active is not None):
            self._fail(f"{name}: link {state.value}: {why}")

    def _fail(self, why: str) -> None:
        with self._cond:
            if self.error is None:
                self.error = why
                log.error("reset: %s; stopping every robot", why)
            self._cond.notify_all()

    # ------------------------------------------------------------------ the main thread
    def wait_cycles(self, n: int, timeout_s: float) -> bool:
        """Block (wall time) until every robot's SIPs have run ``n`` cycles (its odometry is in)."""
        with self._cond:
            return self._cond.wait_for(lambda: all(c >= n for c in self.cycles.values()), timeout_s)

    def _wait(self, cond: Callable[[], bool], timeout_s: float, clock: Callable[[], float]) -> bool:
        end = clock() + timeout_s
        while not cond():
            if self.error is not None:
                raise ResetFailed(self.error)
            if clock() > end:
                return False
            if self.advance is not None:
                self.advance()
            else:
                with self._cond:
                    self._cond.wait(0.05)
        return True

    def _still(self, name: str) -> bool:
        st = self.robots[name].state
        return st is not None and abs(st.v) < 1e-3 and abs(st.w) < math.radians(0.5)

    def run(self, plan: list[RobotPath]) -> dict[str, Pose]:
        """Drive the plan, robot after robot; returns every robot's final estimate. Raises ResetFailed (and
        every robot is commanded zero) when a robot fails, or what interrupted it (KeyboardInterrupt)."""
        try:
            for path in plan:
                name = path.robot
                robot = self.robots[name]
                clock = robot.timer.now
                robot.enable_motors()
                follower = PathFollower(path, self.s, self.limits[name])
                log.info("reset: %s along %d straight moves (%.2f m)", name, len(path.points), path.length_m)
                with self._cond:
                    self._active = (name, follower)
                if not self._wait(lambda: follower.done, self.s.move_timeout_s, clock):
                    raise ResetFailed(f"{name} not at its start pose within {self.s.move_timeout_s:g} s (now at "
                                      f"{self.pose(name)}): check its way and its wheels")
                with self._cond:
                    self._active = None
                self._wait(lambda: self._still(name), 10.0, clock)
            return {n: self.pose(n) for n in self.robots}
        finally:
            with self._cond:
                self._active = None
            self._stop_all()

    def _stop_all(self) -> None:
        """Zero to every robot (never raises; the clients' close follows)."""
        for n, r in self.robots.items():
            try:
                r.set_velocity(0.0, 0.0)
            except Exception:  # noqa: BLE001 - a lost link: the client's close and the watchdog stop it
                log.debug("reset: could not command %s zero", n, exc_info=True)


def wait_initialised(estimators: Mapping[str, PoseEstimator], timeout_s: float, advance: Callable[[], None] | None,
                     clock: Callable[[], float] = time.monotonic) -> list[str]:
    """Wait until every estimator has a pose (camera fixes); the robots still without one."""
    end = clock() + timeout_s
    while clock() <= end:
        left = [n for n, e in estimators.items() if not e.initialised]
        if not left:
            return []
        if advance is not None:
            advance()
        else:
            time.sleep(0.05)
    return [n for n, e in estimators.items() if not e.initialised]
