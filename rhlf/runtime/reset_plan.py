"""Plans of ``rhlf reset``: every robot back to its start pose, one at a time, along collision-free straight moves.

Each robot is a disc (its profile's radius, m). A robot's path is a list of points: at each it turns on the
spot towards the next, drives straight to it, and at the last turns to its start heading. While it moves,
every other robot stands where it is: at its start pose if it has already been moved, else where it stood.
A straight move is clear of another robot when the moving disc keeps ``margin_m`` between the two bodies
all along it; robots parked closer than that (a formation's neighbours) may still move apart, or come
together at their start poses, as long as they never get closer than at the move's ends and never touch.

:func:`plan_reset` tries the robots in every order (depth first, the given order first) with direct moves
and, where a direct move is blocked, a detour through one point beside it (what is left to do depends only on
which robots have moved, so at most 2^n situations are tried); it raises :class:`ResetError`
naming the robot and what blocks it when no order works.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

from rhlf.control.geometry import Pose

__all__ = ["ResetError", "RobotPath", "plan_reset"]


class ResetError(ValueError):
    """No collision-free plan (the message names the robot and what blocks it)."""


@dataclass(frozen=True)
class RobotPath:
    """One robot's moves: the points it drives through (m), the last its start position, then its start
    heading (rad)."""

    robot: str
    start: Pose
    points: tuple[tuple[float, float], ...]
    heading: float

    @property
    def length_m(self) -> float:
        pts = [(self.start.x, self.start.y), *self.points]
        return sum(math.dist(a, b) for a, b in zip(pts, pts[1:]))


def _seg_dist(p: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    n2 = dx * dx + dy * dy
    k = 0.0 if n2 == 0 else min(max(((p[0] - ax) * dx + (p[1] - ay) * dy) / n2, 0.0), 1.0)
    return math.hypot(p[0] - ax - k * dx, p[1] - ay - k * dy)


def _blocker(robot: str, a, b, where: Mapping[str, tuple[float, float]], radii: Mapping[str, float],
             margin_m: float) -> str | None:
    """The robot that the straight move a -> b of ``robot`` would come too close to, or None."""
    for other, p in where.items():
        if other == robot:
            continue
        touch = radii[robot] + radii[other]
        need = min(touch + margin_m, math.dist(a, p), math.dist(b, p))    # never closer than at the ends
        if _seg_dist(p, a, b) < max(need, touch) - 1e-9:
            return other
    return None


def _detours(a, b, width: float) -> list[tuple[float, float]]:
    """Points beside the middle of a -> b, nearest first, on both sides."""
    mx, my = (a[0] + b[0]) / 2, (a[1] + b[1]) / 2
    d = math.dist(a, b)
    nx, ny = ((a[1] - b[1]) / d, (b[0] - a[0]) / d) if d > 0 else (0.0, 1.0)
    return [(mx + s * k * width * nx, my + s * k * width * ny) for k in (1, 2, 3) for s in (1, -1)]


def _path(robot: str, start: Pose, goal: Pose, where, radii, margin_m: float) -> tuple[tuple, str | None]:
    """A clear path of points for ``robot`` (direct, else through one detour point), or ((), the blocker)."""
    a, b = (start.x, start.y), (goal.x, goal.y)
    blocker = _blocker(robot, a, b, where, radii, margin_m)
    if blocker is None:
        return (b,), None
    width = radii[robot] + max(radii.values()) + margin_m
    for w in _detours(a, b, width):
        if _blocker(robot, a, w, where, radii, margin_m) is None and _blocker(robot, w, b, where, radii,
                                                                              margin_m) is None:
            return (w, b), None
    return (), blocker


def plan_reset(current: Mapping[str, Pose], starts: Mapping[str, Pose], radii: Mapping[str, float],
               margin_m: float = 0.1, order: Sequence[str] | None = None) -> list[RobotPath]:
    """The paths, in the order to drive them, that bring every robot of ``current`` (world poses, m and rad)
    to its pose in ``starts``; ``radii`` (m) per robot. Raises ResetError when no order works."""
    missing = [r for r in current if r not in starts or r not in radii]
    if missing:
        raise ResetError(f"no start pose or radius for {', '.join(missing)}")
    names = list(order or current)
    where = {r: (current[r].x, current[r].y) for r in names}
    blocked: dict[str, str] = {}
    dead_ends: set[frozenset[str]] = set()     # robots left from which no order works (where depends on it only)

    def search(left: list[str]) -> list[RobotPath] | None:
        if not left:
            return []
        if frozenset(left) in dead_ends:
            return None
        for r in left:
            pts, blocker = _path(r, current[r], starts[r], where, radii, margin_m)
            if blocker is not None:
                blocked.setdefault(r, blocker)
                continue
            where[r] = (starts[r].x, starts[r].y)
            rest = search([x for x in left if x != r])
            if rest is not None:
                return [RobotPath(r, current[r], pts, starts[r].theta), *rest]
            where[r] = (current[r].x, current[r].y)
        dead_ends.add(frozenset(left))
        return None

    plan = search(names)
    if plan is None:
        why = "; ".join(f"{r}'s way to its start pose is blocked by {b}" for r, b in blocked.items())
        raise ResetError(f"no collision-free order of straight moves: {why or 'every order fails'}: move the "
                         "robots apart by hand")
    return plan
