"""The simulator's world: walls (segments, m), round robots, an ideal sonar, contacts and clearances.

The sonar here is ideal (the nearest point of a wall or a body inside each transducer's cone, no grazing
loss, no noise): the simulator measures the control, the emulator (``aria_link.emulator.sonar``) the sensor.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from rhlf.avoidance.ring import Body
from rhlf.control.geometry import Pose

Wall = tuple[float, float, float, float]
#: Half-angle of a transducer's cone (rad) and the rays sampled across it.
CONE_HALF_RAD = math.radians(15.0)
CONE_RAYS = 7


def _ray_hits(ox: np.ndarray, oy: np.ndarray, dx: np.ndarray, dy: np.ndarray, walls: np.ndarray,
              discs: np.ndarray) -> np.ndarray:
    """Distance (m) along each ray (origins o, unit directions d; arrays of N) to the nearest wall (M x 4) or
    disc (K x 3: x, y, r); inf where a ray meets nothing."""
    best = np.full(ox.shape, np.inf)
    if len(walls):
        ex, ey = (walls[:, 2] - walls[:, 0])[None, :], (walls[:, 3] - walls[:, 1])[None, :]
        wx, wy = walls[:, 0][None, :] - ox[:, None], walls[:, 1][None, :] - oy[:, None]
        den = dx[:, None] * ey - dy[:, None] * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (wx * ey - wy * ex) / den
            u = (wx * dy[:, None] - wy * dx[:, None]) / den
        ok = (np.abs(den) > 1e-12) & (u >= 0.0) & (u <= 1.0) & (t >= 0.0)
        best = np.minimum(best, np.where(ok, t, np.inf).min(axis=1))
    if len(discs):
        cx, cy = discs[:, 0][None, :] - ox[:, None], discs[:, 1][None, :] - oy[:, None]
        b = cx * dx[:, None] + cy * dy[:, None]
        c = cx * cx + cy * cy - discs[:, 2][None, :] ** 2
        disc = b * b - c
        with np.errstate(invalid="ignore"):
            hit = np.where((disc >= 0.0) & (b > 0.0), b - np.sqrt(np.maximum(disc, 0.0)), np.inf)
        hit = np.where(c <= 0.0, 0.0, hit)
        best = np.minimum(best, hit.min(axis=1))
    return best


def point_segment(x: float, y: float, w: Wall) -> float:
    """Distance (m) from (x, y) to a wall."""
    ex, ey = w[2] - w[0], w[3] - w[1]
    ll = ex * ex + ey * ey
    u = 0.0 if ll == 0.0 else max(0.0, min(1.0, ((x - w[0]) * ex + (y - w[1]) * ey) / ll))
    return math.hypot(w[0] + u * ex - x, w[1] + u * ey - y)


@dataclass
class SimWorld:
    """Walls and the robots' bodies; counts contacts (a new touch of two robots, or of a robot and a wall)."""

    walls: tuple[Wall, ...]
    bodies: Mapping[str, Body]
    max_range_m: float = 5.0
    contacts: list[tuple[float, str, str]] = field(default_factory=list)
    """(t s, robot, other robot or "wall") of every new touch."""
    _touching: set = field(default_factory=set)

    def __post_init__(self) -> None:
        self._walls = np.array(self.walls, dtype=float).reshape(-1, 4)

    def ranges(self, name: str, pose: Pose, poses: Mapping[str, Pose]) -> list[float]:
        """Robot ``name``'s ring readings (m) at ``pose`` among the others at ``poses``."""
        ring = self.bodies[name].ring
        if not ring:
            return []
        discs = np.array([(p.x, p.y, self.bodies[r].radius_m) for r, p in poses.items()
                          if r != name and r in self.bodies]).reshape(-1, 3)
        c, s = math.cos(pose.theta), math.sin(pose.theta)
        tx = np.array([t.x for t in ring])
        ty = np.array([t.y for t in ring])
        ox, oy = pose.x + c * tx - s * ty, pose.y + s * tx + c * ty
        spread = np.linspace(-CONE_HALF_RAD, CONE_HALF_RAD, CONE_RAYS)
        a = (pose.theta + np.array([t.th for t in ring]))[:, None] + spread[None, :]
        hits = _ray_hits(np.repeat(ox, CONE_RAYS), np.repeat(oy, CONE_RAYS), np.cos(a).ravel(), np.sin(a).ravel(),
                         self._walls, discs)
        return np.minimum(hits.reshape(len(ring), CONE_RAYS).min(axis=1), self.max_range_m).tolist()

    def gap_along(self, name: str, poses: Mapping[str, Pose], v: float, walls: bool = True,
                  robots: bool = True) -> float:
        """Gap (m) from robot ``name``'s body to the nearest wall and/or robot body straight ahead (behind when
        ``v`` < 0), over the width of its body; inf when the way is free."""
        p, r = poses[name], self.bodies[name].radius_m
        heading = p.theta if v >= 0.0 else p.theta + math.pi
        c, s = math.cos(heading), math.sin(heading)
        offsets = np.linspace(-r, r, 9)
        ox, oy = p.x - s * offsets, p.y + c * offsets
        discs = np.array([(q.x, q.y, self.bodies[o].radius_m) for o, q in poses.items()
                          if robots and o != name and o in self.bodies]).reshape(-1, 3)
        hits = _ray_hits(ox, oy, np.full(9, c), np.full(9, s), self._walls if walls else self._walls[:0], discs)
        return float((hits - np.sqrt(np.maximum(r * r - offsets * offsets, 0.0))).min())

    def clearance(self, name: str, poses: Mapping[str, Pose]) -> float:
        """Gap (m) between robot ``name``'s body and the nearest wall or robot body."""
        p, r = poses[name], self.bodies[name].radius_m
        gaps = [point_segment(p.x, p.y, w) - r for w in self.walls]
        gaps += [math.hypot(p.x - q.x, p.y - q.y) - r - self.bodies[o].radius_m
                 for o, q in poses.items() if o != name and o in self.bodies]
        return min(gaps, default=math.inf)

    def record_contacts(self, t: float, poses: Mapping[str, Pose]) -> None:
        """Count the new touches at time t (s)."""
        now = set()
        names = [n for n in poses if n in self.bodies]
        for i, a in enumerate(names):
            pa, ra = poses[a], self.bodies[a].radius_m
            if any(point_segment(pa.x, pa.y, w) < ra for w in self.walls):
                now.add((a, "wall"))
            for b in names[i + 1:]:
                pb = poses[b]
                if math.hypot(pa.x - pb.x, pa.y - pb.y) < ra + self.bodies[b].radius_m:
                    now.add((a, b))
        for key in sorted(now - self._touching):
            self.contacts.append((t, *key))
        self._touching = now


__all__ = ["SimWorld", "point_segment"]
