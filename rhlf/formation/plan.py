"""Cooperative plans: the motion a robot says it will make over the next seconds, and how a follower uses it.

Every robot publishes, every cycle, the commands it predicts for itself over a short horizon (a :class:`Plan`):

- a scripted group leader its program, saturated to its limits from the command it applies now
  (:func:`program_plan`): its future is known;
- a teleoperated group leader only its current command (:func:`current_plan`, ``known`` False): its future is
  not known, so the plan says no more than its posture's velocity does (a follower only learns the command the
  robot is accelerating towards);
- a follower the commands its tracking law gives along the desired path it predicts, the one it computed from
  its own leaders' plans (:func:`rhlf.control.predict.closed_loop_commands`), so that a column of followers
  predicts consistently down the column.

A follower predicts a leader with a usable plan along it (:func:`rhlf.formation.team.predict_team`); a plan
older than ``max_age_s`` or that no longer covers the present is not usable, and the leader is then predicted
at constant velocity as without plans. Times are s on the clock of the holder (schedule time in a controller,
team time on the bus); commands in m/s and rad/s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from rhlf.control.law import Limits, saturate
from rhlf.formation.leader import LeaderProgram

#: A plan older than this (s) is not used: its robot is predicted at constant velocity.
PLAN_MAX_AGE_S = 0.5
#: Horizon (s) of a scripted leader's plan: a follower's 2 s prediction plus the plan's age on the bus.
LEADER_PLAN_S = 2.5


@dataclass(frozen=True)
class Plan:
    """The commands ``robot`` predicts: ``v[k]``, ``w[k]`` (m/s, rad/s) held over [t0 + k·dt, t0 + (k+1)·dt).

    ``known`` False: the robot's future is not known (a teleoperated leader); ``v``, ``w`` are then its one
    current command.
    """

    robot: str
    t0: float
    dt: float
    v: tuple[float, ...]
    w: tuple[float, ...]
    known: bool = True

    def __post_init__(self) -> None:
        if not self.v or len(self.v) != len(self.w):
            raise ValueError(f"plan of {self.robot}: v and w must be equally long and not empty "
                             f"({len(self.v)}, {len(self.w)})")
        if not self.dt > 0.0:
            raise ValueError(f"plan of {self.robot}: dt must be > 0 s, got {self.dt!r}")
        object.__setattr__(self, "_arrays", (np.asarray(self.v, float), np.asarray(self.w, float)))

    @property
    def end(self) -> float:
        """Time (s) the last command ends."""
        return self.t0 + len(self.v) * self.dt

    def command(self, t: float) -> tuple[float, float]:
        """(v, ω) planned at time t (s): the first command before t0, the last one after the end."""
        k = min(max(int(math.floor((t - self.t0) / self.dt + 1e-9)), 0), len(self.v) - 1)
        return self.v[k], self.w[k]

    def commands(self, t: float, n: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(v, ω) arrays (n,) planned at t + k·dt, k = 0..n-1 (s), as :meth:`command` gives them."""
        va, wa = self._arrays
        if dt == self.dt:
            i0 = int(math.floor((t - self.t0) / self.dt + 1e-9))
            idx = np.arange(i0, i0 + n)
        else:
            idx = np.floor((t + np.arange(n) * dt - self.t0) / self.dt + 1e-9).astype(int)
        np.clip(idx, 0, len(va) - 1, out=idx)
        return va[idx], wa[idx]

    def usable(self, t: float, max_age_s: float = PLAN_MAX_AGE_S) -> bool:
        """Whether a follower at time t (s) predicts along this plan: made at most ``max_age_s`` ago and, when
        the future is known, still covering t (a current command only holds until the next one)."""
        return self.t0 - 1e-9 <= t <= self.t0 + max_age_s and (not self.known or t < self.end)

    def shifted(self, offset_s: float) -> "Plan":
        """The same plan on a clock ``offset_s`` ahead (e.g. team time to schedule time: minus the origin)."""
        return Plan(self.robot, self.t0 + offset_s, self.dt, self.v, self.w, self.known)


def program_plan(robot: str, program: LeaderProgram, t: float, n: int, dt: float, limits: Limits,
                 v_prev: float, w_prev: float, scale: float = 1.0) -> Plan:
    """A scripted leader's plan of n periods from time t (s): its program's commands (times ``scale``, the
    resume ramp) saturated period by period from the command (v_prev m/s, w_prev rad/s) applied before t."""
    vs, ws = [], []
    v, w = v_prev, w_prev
    for k in range(n):
        pv, pw = program.command(t + k * dt)
        v, w, _ = saturate(scale * pv, scale * pw, v, w, dt, limits)
        vs.append(v)
        ws.append(w)
    return Plan(robot, t, dt, tuple(vs), tuple(ws))


def current_plan(robot: str, t: float, dt: float, v: float, w: float) -> Plan:
    """The plan of a robot whose future is not known: its current command (m/s, rad/s) only."""
    return Plan(robot, t, dt, (float(v),), (float(w),), known=False)


def usable_plans(plans: Mapping[str, Plan] | None, t: float, max_age_s: float = PLAN_MAX_AGE_S) -> dict[str, Plan]:
    """The plans a follower at time t (s) may predict along, by robot."""
    return {r: p for r, p in (plans or {}).items() if p.usable(t, max_age_s)}
