"""Sonar as it really is: a cone per transducer, the nearest echo inside it, none at grazing incidence.

A transducer at (x, y) facing ``th`` (world frame, m and rad) sends a cone of half-angle
:attr:`SonarModel.half_angle_rad` (15 deg: a Polaroid 6500 ranger's beam is about 30 deg wide). A smooth wall
reflects like a mirror: it sends an echo back only from where the beam meets it at an incidence (the angle
between the ray and the wall's normal) below :attr:`SonarModel.max_incidence_rad`. So a transducer looking
along a corridor gets no echo from its walls at all (they "vanish"), one looking across it ranges the
perpendicular distance. A robot's round body always has a part facing the transducer, so it echoes whenever it
is inside the cone. The reading is the nearest echo, with seeded Gaussian range noise, capped at
:data:`SONAR_MAX_RANGE_M` (no echo reads as the cap, as the firmware reports it).
"""
from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import Iterable

from .walls import SONAR_MAX_RANGE_M, Segment


@dataclass(frozen=True)
class SonarModel:
    """The ranging physics (m, rad): cone half-angle, the largest incidence a wall still echoes at, range noise
    σ = ``noise_std_m`` + ``noise_fraction`` · range, and the cap."""

    half_angle_rad: float = math.radians(15.0)
    max_incidence_rad: float = math.radians(40.0)
    noise_std_m: float = 0.005
    noise_fraction: float = 0.01
    max_range_m: float = SONAR_MAX_RANGE_M
    rays: int = 9
    """Rays sampled across the cone for walls that the cone meets only in part (the perpendicular is exact)."""


#: Exact ranges (no noise), for tests and comparisons.
NOISELESS = SonarModel(noise_std_m=0.0, noise_fraction=0.0)


def _wall_echo(model: SonarModel, x: float, y: float, th: float, s: Segment) -> float:
    """Nearest echo (m) of one wall segment inside the cone, inf when it sends none back."""
    ex, ey = s.x1 - s.x0, s.y1 - s.y0
    length = math.hypot(ex, ey)
    if length == 0.0:
        return math.inf
    nx, ny = -ey / length, ex / length            # a unit normal
    dist = (x - s.x0) * nx + (y - s.y0) * ny      # signed distance of the transducer to the wall's line
    if dist < 0.0:
        nx, ny, dist = -nx, -ny, -dist            # the normal pointing towards the transducer
    if dist < 1e-9:
        return 0.0
    best = math.inf
    # the perpendicular: incidence 0, the nearest point of the line
    toward = math.atan2(-ny, -nx)
    off = _wrap(toward - th)
    if abs(off) <= model.half_angle_rad:
        u = ((x - dist * nx - s.x0) * ex + (y - dist * ny - s.y0) * ey) / (length * length)
        if 0.0 <= u <= 1.0:
            return dist
    h = model.half_angle_rad
    n = max(2, model.rays)
    for i in range(n):
        a = th - h + 2.0 * h * i / (n - 1)
        dx, dy = math.cos(a), math.sin(a)
        cos_inc = -(dx * nx + dy * ny)            # cos of the angle between the ray and the normal
        if cos_inc <= math.cos(model.max_incidence_rad):
            continue                              # grazing (or away from the wall): the echo goes elsewhere
        t = dist / cos_inc
        px, py = x + t * dx - s.x0, y + t * dy - s.y0
        u = (px * ex + py * ey) / (length * length)
        if 0.0 <= u <= 1.0 and t < best:
            best = t
    return best


def _disc_echo(model: SonarModel, x: float, y: float, th: float, cx: float, cy: float, r: float) -> float:
    """Nearest echo (m) of a round body of radius r at (cx, cy) inside the cone, inf when outside it."""
    d = math.hypot(cx - x, cy - y)
    if d <= r:
        return 0.0
    # the body's angular half-width seen from the transducer widens the cone it can be seen in
    off = abs(_wrap(math.atan2(cy - y, cx - x) - th))
    reach = model.half_angle_rad + math.asin(min(1.0, r / d))
    if off > reach:
        return math.inf
    if off <= model.half_angle_rad:
        return d - r                              # the point facing the transducer is inside the cone
    # only the body's flank is inside: range along the cone's edge ray to the circle
    edge = model.half_angle_rad
    a = th + math.copysign(edge, _wrap(math.atan2(cy - y, cx - x) - th))
    dx, dy = math.cos(a), math.sin(a)
    b = (cx - x) * dx + (cy - y) * dy
    c = d * d - r * r
    disc = b * b - c
    return b - math.sqrt(disc) if disc >= 0.0 and b > 0.0 else math.inf


def sonar_range(model: SonarModel, x: float, y: float, th: float, walls: Iterable[Segment],
                bodies: Iterable[tuple[float, float, float]] = (), rng: random.Random | None = None) -> float:
    """The reading (m) of a transducer at (x, y) facing ``th`` (world frame): the nearest echo of ``walls``
    and of ``bodies`` ((x, y, radius) m) inside its cone, with the model's noise drawn from ``rng`` (None: no
    noise), capped at the model's maximum range (which it reads when nothing echoes)."""
    best = model.max_range_m
    for s in walls:
        best = min(best, _wall_echo(model, x, y, th, s))
    for cx, cy, r in bodies:
        best = min(best, _disc_echo(model, x, y, th, cx, cy, r))
    if best >= model.max_range_m:
        return model.max_range_m
    if rng is not None and (model.noise_std_m or model.noise_fraction):
        best += rng.gauss(0.0, model.noise_std_m + model.noise_fraction * best)
    return min(max(best, 0.0), model.max_range_m)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


__all__ = ["NOISELESS", "SonarModel", "sonar_range"]
