"""An emulated ceiling camera: sees the robots of the world from above and reports their poses late.

The camera takes a picture every ``1/frame_rate_hz`` seconds of the robots inside its field of view (a rectangle
on the floor, world frame, m). Each robot seen gives a :class:`CameraFix` with the *true* image time, delivered
``latency_s`` (plus an optional seeded jitter) later, as a workstation processing the image would. Seeded noise,
dropouts (a robot not found in a frame), wild outliers (a false detection anywhere in the field of view) and
outages (no frames at all) make it as bad as a real one on demand. Everything random comes from one
``random.Random(seed)``, so a run is reproducible.

It knows the world only through a callable returning the true poses, ``{robot id: (x m, y m, θ rad)}``, and time
only through the ``now_s`` passed to :meth:`CeilingCamera.poll` (or a clock callable), so it works with the
emulator's world, with a test's own simulation, with real or virtual clocks. It imports nothing from the client
or from ``rhlf``: the fix record is plain numbers.

Use: call :meth:`CeilingCamera.poll` as time advances (at least at the frame rate; each call takes at most one
frame, with the truth as it is at that call, and the image time is the time of that call). It returns the fixes
whose delivery time has come, in delivery order.
"""

from __future__ import annotations

import heapq
import math
import random
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

__all__ = ["CameraFix", "CameraStats", "CeilingCamera", "FieldOfView"]

_TIME_EPS_S = 1e-9  # a poll this close before a frame's (or a fix's delivery) time takes it (rounding of summed time steps)

TruePoses = Mapping[str, tuple[float, float, float]]


@dataclass(frozen=True)
class FieldOfView:
    """The rectangle of floor the camera sees, world frame, m."""

    x_min_m: float = -5.0
    x_max_m: float = 5.0
    y_min_m: float = -5.0
    y_max_m: float = 5.0

    def __post_init__(self) -> None:
        if not (self.x_max_m > self.x_min_m and self.y_max_m > self.y_min_m):
            raise ValueError("field of view must have x_max_m > x_min_m and y_max_m > y_min_m")

    def contains(self, x_m: float, y_m: float) -> bool:
        """True if the point (m) is inside the rectangle (edges included)."""
        return self.x_min_m <= x_m <= self.x_max_m and self.y_min_m <= y_m <= self.y_max_m


@dataclass(frozen=True)
class CameraFix:
    """One robot's pose as the camera reports it (world frame, m and rad).

    ``theta_rad`` is None for a camera that sees positions only. ``std_m``/``std_rad`` are the camera's stated
    noise (the covariance it would claim). ``outlier`` tells tests which fixes were wild; a consumer must not
    use it.
    """

    robot: str
    t_image_s: float
    """When the image was taken, s."""
    t_delivery_s: float
    """When the fix is delivered (image time plus latency), s."""
    x_m: float
    y_m: float
    theta_rad: float | None
    std_m: float
    std_rad: float
    seq: int
    """Frame number, from 0."""
    outlier: bool = False

    @property
    def cov(self) -> tuple[tuple[float, ...], ...]:
        """The stated covariance: 3×3 (x, y, θ) or 2×2 (x, y) when there is no heading (m², rad²)."""
        p, h = self.std_m**2, self.std_rad**2
        if self.theta_rad is None:
            return ((p, 0.0), (0.0, p))
        return ((p, 0.0, 0.0), (0.0, p, 0.0), (0.0, 0.0, h))


@dataclass
class CameraStats:
    """Counters of a :class:`CeilingCamera`."""

    frames: int = 0
    fixes: int = 0
    """Fixes produced (delivered or still in flight), outliers included."""
    delivered: int = 0
    outliers: int = 0
    dropouts: int = 0
    out_of_view: int = 0
    frames_in_outage: int = 0


class CeilingCamera:
    """An emulated ceiling camera over a world whose true poses ``truth()`` returns.

    Parameters (SI units): ``clock`` gives the time (s) when :meth:`poll` is called without one (a callable, or
    an object with a ``now()`` method such as ``aria_link.clock.VirtualClock``);
    ``field_of_view`` the rectangle seen; ``frame_rate_hz`` the frame rate; ``latency_s`` the delay from image
    to delivery, ``latency_jitter_s`` the standard deviation of a seeded random addition to it (never making it
    negative; with jitter, fixes may arrive out of order); ``noise_std_m``/``noise_std_rad`` the Gaussian noise
    on position and heading; ``dropout_probability`` the chance a visible robot is missed in a frame;
    ``outlier_fraction`` the chance a reported fix is wild (uniform over the field of view, any heading);
    ``heading`` whether fixes carry θ; ``outages`` time intervals [start, end) (s) without frames; ``seed`` the
    random seed; ``start_s`` the time of the first frame (default: the first poll).
    """

    def __init__(
        self,
        truth: Callable[[], TruePoses],
        clock: Callable[[], float] | Any | None = None,
        field_of_view: FieldOfView | None = None,
        frame_rate_hz: float = 10.0,
        latency_s: float = 0.5,
        latency_jitter_s: float = 0.0,
        noise_std_m: float = 0.01,
        noise_std_rad: float = math.radians(1.0),
        dropout_probability: float = 0.0,
        outlier_fraction: float = 0.0,
        heading: bool = True,
        outages: Sequence[tuple[float, float]] = (),
        seed: int = 0,
        start_s: float | None = None,
    ) -> None:
        if not frame_rate_hz > 0.0:
            raise ValueError("frame_rate_hz must be > 0")
        if latency_s < 0.0 or latency_jitter_s < 0.0 or noise_std_m < 0.0 or noise_std_rad < 0.0:
            raise ValueError("latency, jitter and noise must be >= 0")
        for name, p in (("dropout_probability", dropout_probability), ("outlier_fraction", outlier_fraction)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must be in [0, 1]")
        self._truth = truth
        # a plain callable, or a clock object with now() such as aria_link.clock.RealClock/VirtualClock
        self._clock = getattr(clock, "now", clock)
        self.field_of_view = field_of_view or FieldOfView()
        self.period_s = 1.0 / frame_rate_hz
        self.latency_s = latency_s
        self.latency_jitter_s = latency_jitter_s
        self.noise_std_m = noise_std_m
        self.noise_std_rad = noise_std_rad
        self.dropout_probability = dropout_probability
        self.outlier_fraction = outlier_fraction
        self.heading = heading
        self.outages = [(float(a), float(b)) for a, b in outages]
        self.stats = CameraStats()
        self._rng = random.Random(seed)
        self._start_s = start_s
        self._frame_index = 0
        self._seq = 0
        self._in_flight: list[tuple[float, int, CameraFix]] = []
        self._order = 0

    def poll(self, now_s: float | None = None) -> list[CameraFix]:
        """Take a frame if one is due at ``now_s`` (s; default: the clock) and return the fixes delivered by then."""
        if now_s is None:
            if self._clock is None:
                raise ValueError("poll() needs now_s when the camera has no clock")
            now_s = self._clock()
        if self._start_s is None:
            self._start_s = now_s
        due = self._start_s + self._frame_index * self.period_s
        if now_s >= due - _TIME_EPS_S:
            self._take_frame(now_s)
            # next frame on the regular grid; frames missed between polls are skipped, not taken late
            self._frame_index = math.floor((now_s + _TIME_EPS_S - self._start_s) / self.period_s) + 1
        out: list[CameraFix] = []
        while self._in_flight and self._in_flight[0][0] <= now_s + _TIME_EPS_S:      # rounding, as for frames
            out.append(heapq.heappop(self._in_flight)[2])
        self.stats.delivered += len(out)
        return out

    def in_flight(self) -> int:
        """Fixes taken but not yet delivered."""
        return len(self._in_flight)

    def _take_frame(self, t_s: float) -> None:
        seq = self._seq
        self._seq += 1
        if any(a <= t_s < b for a, b in self.outages):
            self.stats.frames_in_outage += 1
            return
        self.stats.frames += 1
        rng, fov = self._rng, self.field_of_view
        poses = self._truth()
        for robot in sorted(poses):
            x, y, th = poses[robot]
            # draw every random number for every robot, so one robot's fate does not shift the others' noise
            dropped = rng.random() < self.dropout_probability
            wild = rng.random() < self.outlier_fraction
            nx, ny, nth = rng.gauss(0.0, 1.0), rng.gauss(0.0, 1.0), rng.gauss(0.0, 1.0)
            wx, wy = rng.uniform(fov.x_min_m, fov.x_max_m), rng.uniform(fov.y_min_m, fov.y_max_m)
            wth = rng.uniform(-math.pi, math.pi)
            jitter = abs(rng.gauss(0.0, self.latency_jitter_s)) if self.latency_jitter_s > 0.0 else 0.0
            if not fov.contains(x, y):
                self.stats.out_of_view += 1
                continue
            if dropped:
                self.stats.dropouts += 1
                continue
            if wild:
                fx, fy, fth = wx, wy, wth
                self.stats.outliers += 1
            else:
                fx = x + self.noise_std_m * nx
                fy = y + self.noise_std_m * ny
                fth = _wrap(th + self.noise_std_rad * nth)
            fix = CameraFix(
                robot=robot,
                t_image_s=t_s,
                t_delivery_s=t_s + self.latency_s + jitter,
                x_m=fx,
                y_m=fy,
                theta_rad=fth if self.heading else None,
                std_m=self.noise_std_m,
                std_rad=self.noise_std_rad,
                seq=seq,
                outlier=wild,
            )
            self.stats.fixes += 1
            heapq.heappush(self._in_flight, (fix.t_delivery_s, self._order, fix))
            self._order += 1


def _wrap(angle_rad: float) -> float:
    """Wrap an angle to [−π, π) (rad)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi
