"""The safety layer between the formation controller and the wheels (SI units throughout).

Each cycle it takes the command (v m/s, w rad/s) the formation controller wants, the robot's sonar echoes as
points in its own frame, and its teammates' broadcast positions in the same frame:

* Echoes within ``teammate_radius_m + teammate_tolerance_m`` of a teammate are the formation's business and
  ignored (a column follower does not brake for its own leader); only the stop distance below is kept to a
  teammate's body (``teammate_radius_m`` about its broadcast position, plus ``teammate_pose_margin_m`` for the
  pose estimates' error) in the robot's path.
* The **stop distance** at speed v is d(v) = v²/(2·a) + v·t_r + margin, a the robot's deceleration limit,
  t_r the reaction time (a control cycle and the sonar's age). Ahead of the robot (the points in its path, a
  corridor of its width plus ``side_margin_m``, straight and turned by half the heading change over a second:
  a robot turning hard may not hold its turn while it brakes) the gap g
  to the nearest obstacle bounds the speed twice: to the v with d(v) = g (so it stops at the stop distance),
  and to g / ``ttc_s`` (the time to collision never below ``ttc_s``). The command is scaled by the smaller
  ratio; rotation in place stays free.
* A **deflection** turns the robot away from unexplained obstacles closer than ``influence_m`` in front of
  it, towards the side of its goal (the desired posture) when an obstacle is dead ahead, and away from a
  teammate's body closer than ``teammate_keep_m``.

:class:`SafetyLayer` keeps the episodes in which it acted (start, end, least speed scale, largest
deflection) for the logs, and reports the free width around the robot (nearest unexplained echo on the left
plus on the right, over a window along it) for the group server's switch to a column.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

from .ring import Body


@dataclass(frozen=True)
class SafetySettings:
    """Tuning of the layer (m, s, rad/s); ``decel_mps2`` is the robot's deceleration limit."""

    decel_mps2: float = 0.3
    reaction_s: float = 0.25
    margin_m: float = 0.05
    ttc_s: float = 2.0
    side_margin_m: float = 0.05
    influence_m: float = 0.45
    deflect_gain_radps: float = 1.0
    deflect_max_radps: float = 0.6
    teammate_radius_m: float = 0.25
    """A teammate's body (m) around its broadcast position: the stop distance is kept to it too."""
    teammate_tolerance_m: float = 0.25
    """Echoes within the teammate's radius plus this (m; its pose's uncertainty) are the teammate's."""
    teammate_pose_margin_m: float = 0.04
    """The stop distance is kept to a teammate's body this much (m) larger than ``teammate_radius_m``: the error of
    the two pose estimates it is placed by (a few cm with the camera), which sonar ranges to walls do not have."""
    teammate_keep_m: float = 0.15
    """A teammate's body closer than this (m) is steered away from, as an obstacle is."""
    teammate_side_margin_m: float = 0.0
    """A teammate this far (m) beside the robot's path counts as in it: it may be moving into it."""
    width_window_m: tuple[float, float] = (-0.5, 1.0)
    """Echoes between these x (m, robot frame) count for the free width."""

    def stop_distance(self, v: float) -> float:
        """Gap (m) the robot needs to stop from speed ``v`` (m/s) at its deceleration, after its reaction time."""
        v = abs(v)
        return v * v / (2.0 * self.decel_mps2) + v * self.reaction_s + self.margin_m

    def speed_for_gap(self, gap: float) -> float:
        """The largest speed (m/s) whose stop distance is ``gap`` (m); 0 inside the margin."""
        room = gap - self.margin_m
        if room <= 0.0:
            return 0.0
        a, tr = self.decel_mps2, self.reaction_s
        return a * (-tr + math.sqrt(tr * tr + 2.0 * room / a))


@dataclass(frozen=True)
class Avoidance:
    """One cycle's outcome: the command out (v m/s, w rad/s), the speed scale and deflection (rad/s) applied,
    the gap ahead (m, inf: free), the stop distance at the command's speed (m), the free width (m, inf: no
    wall on one side), how many echoes a teammate explained, and the scale obstacles alone asked for."""

    v: float
    w: float
    scale: float = 1.0
    deflect_radps: float = 0.0
    gap_m: float = math.inf
    stop_m: float = 0.0
    width_m: float = math.inf
    teammate_echoes: int = 0
    obstacle_scale: float = 1.0
    """The scale the obstacles alone asked for (a teammate inside the stop distance aside)."""

    @property
    def blocked(self) -> bool:
        """True when obstacles (not teammates) hold the robot below half the speed it wants."""
        return self.obstacle_scale < 0.5

    @property
    def acted(self) -> bool:
        """True when the layer changed the command."""
        return self.scale < 0.999 or abs(self.deflect_radps) > 1e-3


@dataclass
class Episode:
    """A span of time (s) in which the layer acted: least speed scale, largest |deflection| (rad/s), least gap (m)."""

    t0: float
    t1: float
    min_scale: float
    max_deflect_radps: float
    min_gap_m: float

    def describe(self) -> str:
        """One line for the logs."""
        return (f"avoidance {self.t0:.1f}-{self.t1:.1f} s: speed down to {100 * self.min_scale:.0f} %, "
                f"turned up to {math.degrees(self.max_deflect_radps):.0f} deg/s, nearest obstacle "
                f"{self.min_gap_m:.2f} m")


def split_echoes(echoes: Sequence[tuple[float, float]], teammates: Sequence[tuple[float, float]],
                 s: SafetySettings) -> tuple[list[tuple[float, float]], list[tuple[float, float]]]:
    """(obstacles, teammates' echoes): echoes near a teammate's position (robot frame, m) are the latter."""
    reach = s.teammate_radius_m + s.teammate_tolerance_m
    obstacles, mates = [], []
    for p in echoes:
        near = any(math.hypot(p[0] - q[0], p[1] - q[1]) <= reach for q in teammates)
        (mates if near else obstacles).append(p)
    return obstacles, mates


def _in_path_frames(points: Sequence[tuple[float, float]], v: float, w: float) -> list[tuple[float, float]]:
    """The points (robot frame, m) in the frames of the robot's path: x along it, y across, for the straight
    path and the one turned by half the heading change over a second (ahead, behind when reversing). Both
    count: a robot turning hard may not hold its turn while it brakes, so what is straight ahead is in its way."""
    sign = 1.0 if v >= 0.0 else -1.0
    turn = 0.5 * w * sign
    turns = (0.0, turn) if abs(turn) > 1e-9 else (0.0,)
    out = []
    for a in turns:
        c, sn = math.cos(a), math.sin(a)
        out += [(c * sign * x + sn * sign * y, -sn * sign * x + c * sign * y) for x, y in points]
    return out


def gap_ahead(points: Sequence[tuple[float, float]], radius: float, v: float, w: float,
              s: SafetySettings) -> float:
    """Gap (m) from the body's front (back when reversing) to the nearest point in its path (the corridor of
    its width plus ``side_margin_m``, straight and turned as :func:`_in_path_frames`); inf when free."""
    best = math.inf
    half = radius + s.side_margin_m
    for ax, ay in _in_path_frames(points, v, w):
        if ax > 0.0 and abs(ay) < half:
            along = ax - math.sqrt(max(radius * radius - ay * ay, 0.0))
            best = min(best, max(along, 0.0))
    return best


def gap_to_discs(centres: Sequence[tuple[float, float]], radius: float, other_radius: float, v: float, w: float,
                 s: SafetySettings) -> float:
    """Gap (m) from the body to the nearest round body of ``other_radius`` (centres in the robot frame) in its
    path (ahead, behind when reversing; straight and turned as :func:`gap_ahead`); inf when none is in the way."""
    reach = radius + other_radius
    best = math.inf
    for ax, ay in _in_path_frames(centres, v, w):
        if ax > 0.0 and abs(ay) < reach + s.teammate_side_margin_m:
            side = min(abs(ay), reach)
            best = min(best, max(ax - math.sqrt(reach * reach - side * side), 0.0))
    return best


def close_teammates(centres: Sequence[tuple[float, float]], radius: float, s: SafetySettings) -> list[tuple[float, float]]:
    """The nearest points of teammates' bodies closer than ``teammate_keep_m`` to the body (robot frame, m):
    the deflection steers away from them too (the formation's transitions can bring two robots side by side)."""
    out = []
    for x, y in centres:
        d = math.hypot(x, y)
        if d > 1e-9 and d - radius - s.teammate_radius_m < s.teammate_keep_m:
            k = (d - s.teammate_radius_m) / d
            out.append((x * k, y * k))
    return out


def deflection(points: Sequence[tuple[float, float]], radius: float, v: float, goal_y: float | None,
               s: SafetySettings) -> float:
    """Turn rate (rad/s) away from obstacles closer than ``influence_m`` in front (behind when reversing)."""
    sign = 1.0 if v >= 0.0 else -1.0
    w = 0.0
    for x, y in points:
        x, y = sign * x, sign * y
        d = math.hypot(x, y)
        gap = d - radius
        if x <= 0.0 or gap >= s.influence_m:
            continue
        push = (1.0 - max(gap, 0.0) / s.influence_m) ** 2 * (x / d)
        side = y if abs(y) > 0.05 or goal_y is None else -goal_y
        w -= math.copysign(push, side) * s.deflect_gain_radps
    w = max(-s.deflect_max_radps, min(s.deflect_max_radps, w))
    return sign * w


def free_width(points: Sequence[tuple[float, float]], radius: float, s: SafetySettings) -> float:
    """Nearest obstacle on the left plus on the right (m) beside the body (|y| >= ``radius``: what is in its
    path is an obstacle ahead, not a wall beside it), within the window along the robot; inf if a side is free."""
    lo, hi = s.width_window_m
    left = min((y for x, y in points if lo <= x <= hi and y >= radius), default=math.inf)
    right = min((-y for x, y in points if lo <= x <= hi and y <= -radius), default=math.inf)
    return left + right


def avoid(v: float, w: float, echoes: Sequence[tuple[float, float]], teammates: Sequence[tuple[float, float]],
          body: Body, s: SafetySettings, goal: tuple[float, float] | None = None) -> Avoidance:
    """The command after the safety layer (see the module docstring); points in the robot frame (m)."""
    obstacles, mates = split_echoes(echoes, teammates, s)
    r = body.radius_m
    stop = s.stop_distance(v)
    gap = gap_ahead(obstacles, r, v, w, s)
    mate_gap = gap_to_discs(teammates, r, s.teammate_radius_m + s.teammate_pose_margin_m, v, w, s)
    scale = mate_scale = 1.0
    if abs(v) > 1e-9:
        if gap < math.inf:
            scale = min(1.0, s.speed_for_gap(gap) / abs(v), gap / s.ttc_s / abs(v))
        if mate_gap < stop:        # even a teammate: never closer than the stop distance
            mate_scale = min(1.0, s.speed_for_gap(mate_gap) / abs(v))
    pushing = obstacles + close_teammates(teammates, r, s)
    defl = deflection(pushing, r, v, goal[1] if goal is not None else None, s) if abs(v) > 0.02 else 0.0
    both = min(scale, mate_scale)
    return Avoidance(v * both, w + defl, both, defl, min(gap, mate_gap), stop, free_width(obstacles, r, s), len(mates),
                     scale)


@dataclass
class SafetyLayer:
    """One robot's layer with its episode log; ``on_episode`` (if given) is called with each finished one."""

    body: Body
    settings: SafetySettings = field(default_factory=SafetySettings)
    on_episode: Callable[[Episode], None] | None = None
    episodes: list[Episode] = field(default_factory=list)
    last: Avoidance | None = None
    last_logged: float | None = None
    """When (s) a caller last logged an action of the layer (for rate-limited logs)."""
    _open: Episode | None = None

    def apply(self, t: float, v: float, w: float, readings: Sequence[float | None],
              teammates: Sequence[tuple[float, float]], goal: tuple[float, float] | None = None) -> Avoidance:
        """The command at time t (s) after the layer, from the ring's ``readings`` (m per transducer) and the
        teammates' positions and goal in the robot frame (m)."""
        a = avoid(v, w, self.body.echoes(readings), teammates, self.body, self.settings, goal)
        self.last = a
        ep = self._open
        if a.acted:
            if ep is None:
                self._open = Episode(t, t, a.scale, abs(a.deflect_radps), a.gap_m)
            else:
                ep.t1 = t
                ep.min_scale = min(ep.min_scale, a.scale)
                ep.max_deflect_radps = max(ep.max_deflect_radps, abs(a.deflect_radps))
                ep.min_gap_m = min(ep.min_gap_m, a.gap_m)
        elif ep is not None:
            self.close_episode()
        return a

    def close_episode(self) -> None:
        """End the open episode (if any), keep it and report it."""
        if self._open is not None:
            self.episodes.append(self._open)
            if self.on_episode is not None:
                self.on_episode(self._open)
            self._open = None


__all__ = ["Avoidance", "Episode", "SafetyLayer", "SafetySettings", "avoid", "deflection", "free_width",
           "gap_ahead", "gap_to_discs", "split_echoes"]
