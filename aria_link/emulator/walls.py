"""Walls of the emulated world: line segments (world frame, m), distances and disc collisions (the sonar's
echoes are :mod:`aria_link.emulator.sonar`'s)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

#: Sonar range reported when no wall is in reach (m), as ARIA's range devices cap readings.
SONAR_MAX_RANGE_M = 5.0


@dataclass(frozen=True, slots=True)
class Segment:
    """A wall from (x0, y0) to (x1, y1), m."""

    x0: float
    y0: float
    x1: float
    y1: float


def rectangle(x_min: float, y_min: float, x_max: float, y_max: float) -> tuple[Segment, ...]:
    """The four walls of an axis-aligned room (m)."""
    return (
        Segment(x_min, y_min, x_max, y_min), Segment(x_max, y_min, x_max, y_max),
        Segment(x_max, y_max, x_min, y_max), Segment(x_min, y_max, x_min, y_min),
    )


class Walls:
    """A set of wall segments with the queries the emulator's motion model needs."""

    def __init__(self, segments: Iterable[Segment | Sequence[float]] = ()) -> None:
        self.segments: tuple[Segment, ...] = tuple(
            s if isinstance(s, Segment) else Segment(*map(float, s)) for s in segments)

    def __bool__(self) -> bool:
        return bool(self.segments)

    def distance(self, x: float, y: float) -> float:
        """Distance (m) from (x, y) to the nearest wall (inf without walls)."""
        best = math.inf
        for s in self.segments:
            ex, ey = s.x1 - s.x0, s.y1 - s.y0
            ll = ex * ex + ey * ey
            u = 0.0 if ll == 0.0 else max(0.0, min(1.0, ((x - s.x0) * ex + (y - s.y0) * ey) / ll))
            px, py = s.x0 + u * ex - x, s.y0 + u * ey - y
            best = min(best, math.hypot(px, py))
        return best

    def collides(self, x: float, y: float, radius: float) -> bool:
        """Does a disc of ``radius`` (m) at (x, y) touch a wall?"""
        return self.distance(x, y) < radius


__all__ = ["SONAR_MAX_RANGE_M", "Segment", "Walls", "rectangle"]
