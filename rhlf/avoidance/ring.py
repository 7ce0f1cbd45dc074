"""A robot's body and sonar ring in its own frame (x forward, y left; m, rad), and echoes as points."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

from rhlf.control.geometry import Pose


@dataclass(frozen=True)
class Transducer:
    """One sonar disc: mounting position (m) and heading (rad) in the robot frame."""

    x: float
    y: float
    th: float


@dataclass(frozen=True)
class Body:
    """A round robot of ``radius_m`` (m) with its sonar ring; readings at or beyond ``max_range_m`` mean no echo."""

    radius_m: float
    ring: tuple[Transducer, ...] = ()
    max_range_m: float = 5.0

    def echoes(self, readings: Sequence[float | None]) -> list[tuple[float, float]]:
        """Echo points (x, y) m in the robot frame of ``readings`` (m per transducer, None: not read yet)."""
        out = []
        for tr, r in zip(self.ring, readings):
            if r is None or r >= self.max_range_m - 1e-6:
                continue
            out.append((tr.x + r * math.cos(tr.th), tr.y + r * math.sin(tr.th)))
        return out


def to_robot_frame(own: Pose, x: float, y: float) -> tuple[float, float]:
    """A world point (m) in the frame of a robot at ``own``."""
    dx, dy = x - own.x, y - own.y
    c, s = math.cos(own.theta), math.sin(own.theta)
    return (c * dx + s * dy, -s * dx + c * dy)


def teammates_in_frame(own: Pose, teammates: Mapping[str, Pose] | Iterable[Pose]) -> list[tuple[float, float]]:
    """Teammates' broadcast positions in the frame of a robot at ``own`` (m)."""
    poses = teammates.values() if isinstance(teammates, Mapping) else teammates
    return [to_robot_frame(own, p.x, p.y) for p in poses]


__all__ = ["Body", "Transducer", "teammates_in_frame", "to_robot_frame"]
