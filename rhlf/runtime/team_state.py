"""What an agent knows about the other robots: their latest postures from the bus, how old they are, their states.

:class:`TeamView` is fed by the bus callbacks (posture and status messages, already validated and authorised)
and read by the control loop. A posture is *fresh* when it arrived at most ``stale_after_s`` ago on the
reader's own monotonic clock (``mono``; without one, when its estimate time is at most that much older than
the reader's time), judged by :class:`~rhlf.runtime.liveness.SilenceCheck` (a check that itself ran late gives
the pending bus callbacks a grace before it calls a posture stale); a robot whose agent says ``stopped``, ``link_lost`` or ``exited`` is *down* whatever the
age of its last posture. Postures are extrapolated to the reader's time along the robot's reported (v, ω) arc,
so a follower sees its leader "now" rather than when the leader's SIP arrived.
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Callable, Iterable, Mapping

from rhlf.control.law import arc_step
from rhlf.formation.desired import RobotState
from rhlf.control.geometry import Pose
from rhlf.formation.plan import Plan

from .liveness import SilenceCheck
from .messages import Message

#: Agent states in which a robot does not move and will not until told (its followers must stop).
DOWN_STATES = frozenset({"stopped", "link_lost", "exited"})


@dataclass(frozen=True)
class PostureRecord:
    """The latest posture of one robot: estimate time (s), pose (m, rad), v (m/s), ω (rad/s), its agent's state."""

    robot: str
    t_pose: float
    pose: Pose
    v: float
    w: float
    state: str
    seq: int
    arrival: float | None = None
    """When it arrived (s, the reader's monotonic clock), if the reader has one."""
    std: tuple[float, float, float] | None = None
    """The estimate's standard deviations (σx m, σy m, σθ rad), if the posture gave them."""

    def state_at(self, t: float, max_extrapolation_s: float) -> RobotState:
        """The robot's state extrapolated to time t (s), by at most ``max_extrapolation_s`` (s), with the
        estimate's standard deviations as its covariance (the follower weighs the estimate by them)."""
        dt = min(max(t - self.t_pose, 0.0), max_extrapolation_s)
        pose = arc_step(self.pose, self.v, self.w, dt) if dt > 0 else self.pose
        return RobotState(pose, self.v, self.w, self.std)


class TeamView:
    """Latest postures and states of the other robots (thread-safe)."""

    def __init__(self, stale_after_s: float, mono: Callable[[], float] | None = None) -> None:
        self.stale_after_s = stale_after_s
        self.mono = mono
        self._postures: dict[str, PostureRecord] = {}
        self._states: dict[str, tuple[str, str]] = {}
        self._plans: dict[str, Plan] = {}
        self._stale: dict[str, SilenceCheck] = {}
        self._lock = threading.Condition()

    def on_posture(self, msg: Message) -> None:
        b = msg.body
        self._keep(PostureRecord(b["robot"], float(b["t_pose"]), Pose(b["x"], b["y"], b["theta"]), float(b["v"]),
                                 float(b["w"]), b["state"], msg.seq, self.mono() if self.mono is not None else None,
                                 tuple(b["std"]) if b.get("std") is not None else None))

    def on_neighbours(self, msg: Message) -> None:
        """Keep the teammates of a server's ``neighbours`` message (their postures as it relayed them)."""
        arrival = self.mono() if self.mono is not None else None
        for robot, t_pose, x, y, theta, v, w in msg.body["near"]:
            self._keep(PostureRecord(robot, float(t_pose), Pose(x, y, theta), float(v), float(w), "running", msg.seq,
                                     arrival))

    def _keep(self, rec: PostureRecord) -> None:
        with self._lock:
            old = self._postures.get(rec.robot)
            if old is not None and (rec.t_pose < old.t_pose or (rec.t_pose == old.t_pose and rec.seq <= old.seq)):
                return  # duplicate or out of date
            self._postures[rec.robot] = rec
            self._states[rec.robot] = (rec.state, "")
            self._lock.notify_all()

    def on_plan(self, msg: Message) -> None:
        """Keep a robot's cooperative plan (team time), the newest by its start time."""
        b = msg.body
        plan = Plan(b["robot"], float(b["t0"]), float(b["dt"]), tuple(b["v"]), tuple(b["w"]), b.get("known", True))
        with self._lock:
            old = self._plans.get(plan.robot)
            if old is None or plan.t0 > old.t0:
                self._plans[plan.robot] = plan

    def plans(self, robots: Iterable[str]) -> dict[str, Plan]:
        """The latest plans of the robots that published one (team time; the reader judges their age)."""
        with self._lock:
            return {r: self._plans[r] for r in robots if r in self._plans}

    def on_status(self, msg: Message) -> None:
        with self._lock:
            self._states[msg.body["robot"]] = (msg.body["state"], msg.body.get("reason", ""))
            self._lock.notify_all()

    def posture(self, robot: str) -> PostureRecord | None:
        with self._lock:
            return self._postures.get(robot)

    def robots(self) -> list[str]:
        """The robots a posture has been received from."""
        with self._lock:
            return list(self._postures)

    def state(self, robot: str) -> tuple[str, str] | None:
        """(state, reason) last reported by the robot's agent, or None."""
        with self._lock:
            return self._states.get(robot)

    def problem(self, robots: Iterable[str], t: float, late_s: float = 0.0) -> str | None:
        """Why the robots' data cannot be used at time t (s): missing, stale or down; None if all is well.
        ``late_s``: how late (s) the checking cycle itself ran (:class:`~rhlf.runtime.liveness.SilenceCheck`)."""
        now = self.mono() if self.mono is not None else None
        with self._lock:
            for r in robots:
                st = self._states.get(r)
                if st is not None and st[0] in DOWN_STATES:
                    return f"leader {r} is {st[0]}" + (f" ({st[1]})" if st[1] else "")
                p = self._postures.get(r)
                if p is None:
                    return f"no posture of leader {r} yet"
                age = now - p.arrival if now is not None and p.arrival is not None else t - p.t_pose
                stale = self._stale.setdefault(r, SilenceCheck(self.stale_after_s))
                if stale.over(age, now if now is not None else t, late_s):
                    return f"posture of leader {r} is {age:.2f} s old (limit {self.stale_after_s:g} s)"
        return None

    def fresh_states_at(self, t: float) -> dict[str, RobotState]:
        """Every robot whose posture is fresh (see the module docstring), extrapolated to time t (s)."""
        now = self.mono() if self.mono is not None else None
        with self._lock:
            recs = [p for p in self._postures.values()
                    if (now - p.arrival if now is not None and p.arrival is not None else t - p.t_pose)
                    <= self.stale_after_s + 1e-9]
        return {p.robot: p.state_at(t, self.stale_after_s) for p in recs}

    def states_at(self, robots: Iterable[str], t: float) -> Mapping[str, RobotState]:
        """The robots' states extrapolated to time t (s), for those with a posture."""
        with self._lock:
            recs = [self._postures[r] for r in robots if r in self._postures]
        return {p.robot: p.state_at(t, self.stale_after_s) for p in recs}

    def wait_fresh(self, robots: Iterable[str], t: float, timeout_s: float, on_time_s: float = math.inf) -> bool:
        """Block (wall time, at most ``timeout_s``) until every robot has a posture of time >= t (s), is down,
        or was already late: its newest posture is older than ``on_time_s`` before t."""
        names = tuple(robots)

        def ready() -> bool:
            for r in names:
                st = self._states.get(r)
                if st is not None and st[0] in DOWN_STATES:
                    continue
                p = self._postures.get(r)
                if p is None or t - p.t_pose > on_time_s + 1e-9:
                    continue
                if p.t_pose < t - 1e-9:
                    return False
            return True

        with self._lock:
            return self._lock.wait_for(ready, timeout_s)
