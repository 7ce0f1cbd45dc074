"""Vectorised closed-loop predictors: the cost of many candidate gain sets over one horizon at once.

Both take the current tracking error e = (e_x, e_y, e_θ) (m, m, rad), the desired motion and arrays of
candidate gains, and return one predicted cost per candidate. All candidates advance together, so the
cost of a decision is a fixed number of numpy operations whatever the number of candidates.

* :func:`paper_costs` is Section 2.4 as printed: the closed loop of eq. (8) (no saturation) with v_d, ω_d
  held, integrated by explicit Euler at the sampling period, cost eqs. (13)–(15):
  J = Σ_k h·q·|e_k|² + ½|e(T)|².
* :func:`sampled_costs` models what the robot really does: the command of the law is computed at each
  sample, saturated to the velocity and acceleration limits, held for the period, and both the robot and
  the desired posture move along exact arcs; v_d and ω_d may follow a predicted sequence (leader-motion
  prediction). Weighted running and terminal costs.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .control import Limits


def _sinc(x: np.ndarray) -> np.ndarray:
    """sin(x)/x elementwise with 1 at 0 (exact: sin(x)/x rounds to 1 for any tiny non-zero x)."""
    return np.divide(np.sin(x), x, out=np.ones_like(x), where=x != 0.0)


def paper_costs(e0, v_d: float, w_d: float, k_x: np.ndarray, k_theta: np.ndarray, *, horizon_s: float = 1.0,
                dt: float = 0.1, q=(0.01, 0.01, 0.01)) -> np.ndarray:
    """Predicted cost of eqs. (13)–(15) for candidate gains (arrays of one shape) along eq. (8).

    :param e0: current error (m, m, rad).
    :param v_d, w_d: desired velocities (m/s, rad/s), held over the horizon.
    :param horizon_s: T (s); ``dt``: Euler step (s); ``q``: running weights (q_x, q_y, q_θ).
    """
    steps = int(round(horizon_s / dt))
    shape = np.broadcast(k_x, k_theta).shape
    e0x, e0y, e0t = float(e0[0]), float(e0[1]), float(e0[2])
    qx, qy, qt = (qi * dt for qi in q)
    cost0 = qx * e0x * e0x + qy * e0y * e0y + qt * e0t * e0t      # same for every candidate
    hvd, hwd = dt * v_d, dt * w_d
    decay_x, decay_t = 1.0 - dt * np.asarray(k_x, float), 1.0 - dt * np.asarray(k_theta, float)
    hkt = dt * np.asarray(k_theta, float)
    # first Euler step from the common initial error: scalar sin and sinc
    s0 = np.sin(e0t)
    corr = hvd * e0y * (s0 / e0t if e0t != 0.0 else 1.0)
    hw = hwd + hkt * e0t + corr
    ex, ey, eth = e0x * decay_x + e0y * hw, (e0y + hvd * s0) - e0x * hw, e0t * decay_t - corr
    ex, ey, eth = (np.broadcast_to(a, shape) for a in (ex, ey, eth))
    sx = np.zeros(shape)
    sy = np.zeros(shape)
    st = np.zeros(shape)
    for _ in range(steps - 1):
        sx += ex * ex
        sy += ey * ey
        st += eth * eth
        s = np.sin(eth)
        corr = (hvd * ey) * np.divide(s, eth, out=np.ones(shape), where=eth != 0.0)   # h·v_d·e_y·sinc(e_θ)
        hw = hkt * eth + corr
        hw += hwd                                                                   # h·ω
        ex, ey, eth = ex * decay_x + ey * hw, ey + hvd * s - ex * hw, eth * decay_t - corr
    return cost0 + qx * sx + qy * sy + qt * st + 0.5 * (ex * ex + ey * ey + eth * eth)


@dataclass(frozen=True)
class SampledCost:
    """Weights of :func:`sampled_costs` on (e_x², e_y², e_θ²): running ``q`` (per second), terminal ``p``.

    With ``cost_to_go`` the terminal cost is instead each candidate's own infinite-horizon cost-to-go
    under the running weights (see :func:`cost_to_go`), which removes the myopia of a short horizon.
    """

    q: tuple[float, float, float] = (1.0, 8.0, 0.25)
    p: tuple[float, float, float] = (1.0, 16.0, 0.5)
    cost_to_go: bool = False
    vd_floor: float = 0.03


def cost_to_go(ex, ey, eth, k_x, k_y, k_theta, v_d: float, q=(1.0, 1.0, 1.0), vd_floor: float = 0.03):
    """Infinite-horizon cost ∫ q·e² dt of the law's linearisation from e, for gains held (vectorised).

    Linearised on a straight line: ė_x = −k_x e_x; ė_y = v_d e_θ, ė_θ = −k_θ e_θ − k_y v_d e_y. The e_y–e_θ
    part solves AᵀP + PA = −diag(q_y, q_θ) in closed form: with a = v_d,
    r = q_y/(2 k_y a), s = (q_θ + q_y/k_y)/(2 k_θ), p = k_y s + k_θ q_y/(2 k_y a²). |v_d| is floored at
    ``vd_floor`` (m/s): with v_d = 0, e_y cannot be removed at all and its cost-to-go is infinite.
    """
    a = v_d if abs(v_d) >= vd_floor else (vd_floor if v_d >= 0 else -vd_floor)
    qx, qy, qt = q
    r = qy / (2.0 * k_y * a)
    s = (qt + qy / k_y) / (2.0 * k_theta)
    p = k_y * s + k_theta * qy / (2.0 * k_y * a * a)
    return qx * ex * ex / (2.0 * k_x) + p * ey * ey + 2.0 * r * ey * eth + s * eth * eth


def sampled_costs(e0, vd_seq: np.ndarray, wd_seq: np.ndarray, k_x: np.ndarray, k_y: np.ndarray,
                  k_theta: np.ndarray, *, dt: float = 0.1, limits: Limits | None = None, v_prev: float = 0.0,
                  w_prev: float = 0.0, weights: SampledCost = SampledCost(),
                  increments: np.ndarray | None = None) -> np.ndarray:
    """Predicted cost of the sampled, saturated closed loop for candidate gains (arrays of one shape).

    :param e0: current error (m, m, rad).
    :param vd_seq, wd_seq: desired velocities (m/s, rad/s) for each of the horizon's periods.
    :param dt: sampling period (s); the horizon is ``len(vd_seq) * dt``.
    :param limits: saturation applied to the predicted commands (None: none).
    :param v_prev, w_prev: command applied over the last period (m/s, rad/s), for the acceleration limits.
    :param increments: optional (N, 3) motion of the desired posture over each period, in its own frame at
        the start of the period (m, m, rad), e.g. from a prediction of the leaders; default: arcs of
        (v_d, ω_d).
    """
    shape = np.broadcast(k_x, k_y, k_theta).shape
    ex = np.full(shape, float(e0[0]))
    ey = np.full(shape, float(e0[1]))
    eth = np.full(shape, float(e0[2]))
    vp = np.full(shape, float(v_prev))
    wp = np.full(shape, float(w_prev))
    qx, qy, qt = (qi * dt for qi in weights.q)
    cost = np.zeros(shape)
    half = 0.5 * dt
    vd_seq, wd_seq = np.asarray(vd_seq, float), np.asarray(wd_seq, float)
    if increments is None:
        hd = wd_seq * half
        ld = vd_seq * dt * _sinc(hd)
        increments = np.column_stack([ld * np.cos(hd), ld * np.sin(hd), wd_seq * dt])
    for vd, wd, (adx, ady, dth) in zip(vd_seq.tolist(), wd_seq.tolist(), np.asarray(increments, float).tolist()):
        cost += qx * ex * ex + qy * ey * ey + qt * eth * eth
        c, s = np.cos(eth), np.sin(eth)
        v = vd * c + k_x * ex
        w = wd + k_theta * eth + (k_y * vd) * ey * np.divide(s, eth, out=np.ones(shape), where=eth != 0.0)
        if limits is not None:
            dv, dw = limits.a_max * dt, limits.alpha_max * dt
            v = np.minimum(np.maximum(v, np.maximum(vp - dv, -limits.v_max)), np.minimum(vp + dv, limits.v_max))
            w = np.minimum(np.maximum(w, np.maximum(wp - dw, -limits.w_max)), np.minimum(wp + dw, limits.w_max))
            vp, wp = v, w
        # robot's arc: chord length v·dt·sinc(φ/2) at angle φ/2, then rotate the error by −φ
        h = w * half
        ch, sh = np.cos(h), np.sin(h)
        chord = (v * dt) * np.divide(sh, h, out=np.ones(shape), where=h != 0.0)
        px = ex + c * adx - s * ady - chord * ch
        py = ey + s * adx + c * ady - chord * sh
        cp = 1.0 - 2.0 * sh * sh
        sp = 2.0 * sh * ch
        ex, ey = cp * px + sp * py, cp * py - sp * px
        eth = eth + (dth - 2.0 * h)
    if weights.cost_to_go:
        return cost + cost_to_go(ex, ey, eth, k_x, k_y, k_theta, float(vd_seq[-1]), weights.q, weights.vd_floor)
    px_, py_, pt_ = weights.p
    return cost + px_ * ex * ex + py_ * ey * ey + pt_ * eth * eth


def noise_covariance(k_x: np.ndarray, k_y: np.ndarray, k_theta: np.ndarray, v_d: float, dt: float,
                     sigma_e: float, sigma_theta: float) -> np.ndarray:
    """Stationary variances (…, 3) of (e_x, e_y, e_θ) caused by noise in the measured error, per candidate.

    The controller sees e + n with n white, std ``sigma_e`` (m) on e_x and e_y and ``sigma_theta`` (rad) on e_θ
    (pose-estimate noise of the robot and its leaders). Linearised on a straight line and sampled at dt with the
    command held: e_x ← (1 − k_x dt) e_x − k_x dt n_x, and for z = (e_y, e_θ), z ← A z + B n with
    A = I + F dt + (F dt)²/2, F = [[0, v_d], [−k_y v_d, −k_θ]], B = −[[0, 0], [k_y v_d, k_θ]]·dt (applied through
    the first-order hold). The variances solve P = A P Aᵀ + B Σ Bᵀ (batched 4×4 linear solves). Unstable or
    marginal candidates get +inf.
    """
    kx, ky, kt = np.broadcast_arrays(np.asarray(k_x, float), np.asarray(k_y, float), np.asarray(k_theta, float))
    shape = kx.shape
    a = 1.0 - kx * dt
    with np.errstate(divide="ignore", invalid="ignore"):
        pxx = np.where(np.abs(a) < 1.0, (kx * dt * sigma_e) ** 2 / (1.0 - a * a), np.inf)
    f = np.zeros(shape + (2, 2))
    f[..., 0, 1] = v_d
    f[..., 1, 0] = -ky * v_d
    f[..., 1, 1] = -kt
    fd = f * dt
    amat = np.eye(2) + fd + fd @ fd / 2.0
    b = np.zeros(shape + (2, 2))
    b[..., 1, 0] = -ky * v_d * dt
    b[..., 1, 1] = -kt * dt
    sig = np.diag([sigma_e ** 2, sigma_theta ** 2])
    w = b @ sig @ np.swapaxes(b, -1, -2)
    # vec(P) = (I - A⊗A)^-1 vec(W), batched
    kron = np.einsum("...ij,...kl->...ikjl", amat, amat).reshape(shape + (4, 4))
    lhs = np.eye(4) - kron
    vecw = w.reshape(shape + (4,))
    out = np.empty(shape + (3,))
    out[..., 0] = pxx
    try:
        vecp = np.linalg.solve(lhs, vecw[..., None])[..., 0]
    except np.linalg.LinAlgError:
        vecp = np.full(shape + (4,), np.inf)
    out[..., 1] = vecp[..., 0]
    out[..., 2] = vecp[..., 3]
    rho = np.max(np.abs(np.linalg.eigvals(amat)), axis=-1)
    out[..., 1:][rho >= 1.0] = np.inf
    return out
