"""Smoothing of the estimated poses a follower sees, consistently with the velocities that move them.

A follower gets, every sample, each robot's estimated pose with its covariance and the body velocities (v m/s,
ω rad/s) the robot applied over the last period. :class:`PoseFilter` is a Kalman filter of one robot's pose:
it predicts the last filtered pose along the exact arc of those velocities (so a robot that drives is not
lagged) and corrects it with the new estimate, weighted by the estimate's covariance against the prediction's.
The prediction's uncertainty grows per period by the velocity uncertainty ``velocity_std`` (σ_v m/s,
σ_ω rad/s) times the period. With the velocities known to that accuracy, the filtered pose's noise is a
fraction of the estimate's (about 0.2× in position and 0.15× in heading for 1 cm / 1.5° estimates at 0.1 s
periods and the defaults), and the desired posture computed from the filtered leaders, with its analytic
derivative, inherits it.

An estimate without covariance is taken as it is (and restarts the filter); so is one after a gap longer than
``max_gap_s`` or from the past.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rhlf.control.geometry import Pose, wrap_angle
from rhlf.control.law import arc_step

#: Default uncertainty of a robot's reported velocities over one period (σ_v m/s, σ_ω rad/s): a SIP's wheel speeds
#: resolve 1 mm/s, so 1 cm/s and 0.01 rad/s leave room for slip. (0.02 m/s and 0.05 rad/s smoothed the heading
#: less, and a leader-frame SBOS follower 1 m away then chased its leader's heading noise: steady RMS ‖e‖ 0.0088
#: against 0.0074 on `switch` R2 under 1 cm / 1.5° estimates.)
VELOCITY_STD = (0.01, 0.01)
#: Longest time between two estimates (s) over which the filter predicts; longer gaps restart it.
MAX_GAP_S = 1.0


def as_covariance(cov) -> np.ndarray | None:
    """A 3 × 3 pose covariance (m², m·rad, rad²) from a 3 × 3 nested sequence, a 3-vector of σ (m, m, rad), or None."""
    if cov is None:
        return None
    if type(cov) is np.ndarray and cov.shape == (3, 3):          # the filters' own: already checked
        return cov
    a = np.asarray(cov, dtype=float)
    if a.shape == (3,):
        return np.diag(a * a)
    if a.shape != (3, 3) or not np.all(np.isfinite(a)):
        raise ValueError(f"pose covariance must be 3 x 3 (or three standard deviations), got shape {a.shape}")
    return a


_EYE = np.eye(3)


def _inverse3(m: np.ndarray) -> np.ndarray:
    """Inverse of a 3 × 3 matrix by its adjugate (no LAPACK call: a few µs, and no GIL released mid-cycle)."""
    (a, b, c), (d, e, f), (g, h, i) = m.tolist()
    co = (e * i - f * h, c * h - b * i, b * f - c * e,
          f * g - d * i, a * i - c * g, c * d - a * f,
          d * h - e * g, b * g - a * h, a * e - b * d)
    det = a * co[0] + b * co[3] + c * co[6]
    return np.array(co).reshape(3, 3) / det


@dataclass
class PoseFilter:
    """Kalman filter of one robot's pose (see the module doc); :meth:`update` once per sample."""

    velocity_std: tuple[float, float] = VELOCITY_STD
    max_gap_s: float = MAX_GAP_S
    _t: float | None = field(default=None, init=False, repr=False)
    _pose: Pose | None = field(default=None, init=False, repr=False)
    _p: np.ndarray | None = field(default=None, init=False, repr=False)

    def reset(self) -> None:
        """Forget the filtered pose."""
        self._t, self._pose, self._p = None, None, None

    @property
    def covariance(self) -> np.ndarray | None:
        """Covariance of the filtered pose (m², m·rad, rad²), None before the first estimate with one."""
        return self._p

    def update(self, t: float, pose: Pose, cov: np.ndarray | None, v: float, w: float) -> Pose:
        """The filtered pose at time t (s) from the estimate ``pose`` with covariance ``cov`` and the velocities
        v (m/s), w (rad/s) the robot applied since the last update."""
        span = None if self._t is None else t - self._t
        if cov is None or span is None or span <= 0.0 or span > self.max_gap_s:
            self._t, self._pose, self._p = t, pose, cov
            return pose
        pred = arc_step(self._pose, v, w, span)
        sv, sw = self.velocity_std[0] * span, self.velocity_std[1] * span
        p = self._p + (sv * sv, sv * sv, sw * sw) * _EYE
        innov = np.array([pose.x - pred.x, pose.y - pred.y, wrap_angle(pose.theta - pred.theta)])
        gain = p @ _inverse3(p + cov)                            # P (P + R)^-1
        corr = (gain @ innov).tolist()
        self._t = t
        self._pose = Pose(pred.x + corr[0], pred.y + corr[1], pred.theta + corr[2])
        self._p = p - gain @ p
        return self._pose


def pose_std(cov: np.ndarray | None) -> tuple[float, float]:
    """(σ position m, σ heading rad) of a pose covariance: the root mean of the x, y variances, and θ's."""
    if cov is None:
        return 0.0, 0.0
    return math.sqrt(0.5 * (cov[0, 0] + cov[1, 1])), math.sqrt(cov[2, 2])
