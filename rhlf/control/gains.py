"""Gain selection: constant gains, the paper's receding-horizon choice, and the `fast` receding horizon.

Every policy answers :meth:`GainPolicy.select` for one follower at one sample and returns a
:class:`GainDecision`. Modes (see :func:`make_gain_policy`):

``constant``
    Fixed gains, by default the paper's k_x = 0.1, k_θ = 0.3 (k_y = 1: eq. 7).
``paper``
    Section 2.4 as printed: for candidate (k_x, k_θ) on a grid over the paper's bounds k_x ∈ [0.01, 0.5],
    k_θ ∈ [0.01, 0.3] (plus the constant gains themselves), predict eq. (8) over T = 1 s, minimise
    eqs. (13)–(15) with q = 0.01, all candidates at once with numpy. Condition (16) (k ≥ q) holds on the
    whole box. :class:`ScipyPaperGains` solves the same problem with scipy.optimize, for comparison.
``fast``
    Our design: the law ω = ω_d + k_θ e_θ + k_y v_d e_y sinc(e_θ) (see :mod:`rhlf.control.law`), with
    (k_x, k_y, k_θ) picked each sample from a candidate grid by predicting the *sampled, saturated*
    closed loop (the robot's real velocity and acceleration limits instead of a gain box) over a 2 s
    horizon, with the desired motion extrapolated from its measured rate of change (leader-motion
    prediction), under a cost that weighs e_y and the terminal error most. Stability: between changes of
    k_y, V = ½(e_x² + e_y²) + e_θ²/(2k_y) has V̇ = −k_x e_x² − (k_θ/k_y) e_θ² ≤ 0 whatever k_x, k_θ do;
    k_y may change only where that does not raise V at the instant, or (to a lower k_y) by no more than V
    has fallen since the last change (see :meth:`FastGains.admissible`), except when the follower's relation
    changes (a new problem starts). So V stays bounded by its value at the start of the relation.
"""
from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy import optimize

from rhlf.control.law import Gains, Limits, P3DX_LIMITS, lyapunov
from rhlf.control import predict_jit
from rhlf.control.predict import (PaperPredictor, SampledCost, SampledPredictor, noise_covariance, paper_costs, resolve_backend,
                      sampled_costs)

#: The paper's constant gains (Figs. 9–10).
PAPER_CONSTANT = Gains(0.1, 0.3)
#: The paper's gain bounds (k_x, k_θ), 1/s.
PAPER_KX_BOUNDS = (0.01, 0.5)
PAPER_KTHETA_BOUNDS = (0.01, 0.3)


@dataclass(frozen=True)
class GainContext:
    """What a gain policy may use at one sample.

    e: tracking error (m, m, rad); v_d, w_d: desired velocities (m/s, rad/s); vd_rate, wd_rate: their
    measured rates of change (m/s², rad/s²); v_prev, w_prev: last applied command; dt: sampling period (s);
    relation_changed: True at the first sample of a new relation (formation switch); path: optional
    predicted (v_d per period, ω_d per period, desired increments (N, 3)) from :mod:`rhlf.formation.team`;
    error_noise: optional (σ m, σ rad) of the noise in the measured error, from the poses' covariances (the
    `fast` mode then weighs it as its ``error_noise``).
    """

    e: np.ndarray
    v_d: float
    w_d: float
    v_prev: float = 0.0
    w_prev: float = 0.0
    dt: float = 0.1
    vd_rate: float = 0.0
    wd_rate: float = 0.0
    relation_changed: bool = False
    path: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    error_noise: tuple[float, float] | None = None


@dataclass(frozen=True)
class GainDecision:
    """Chosen gains, their predicted cost (None for constant gains) and the decision time (s)."""

    gains: Gains
    predicted_cost: float | None
    decision_time_s: float


class GainPolicy(Protocol):
    """A gain selector for one follower (may keep state between samples)."""

    name: str

    def select(self, ctx: GainContext) -> GainDecision: ...

    def reset(self) -> None: ...


@dataclass
class ConstantGains:
    """Always the same gains."""

    gains: Gains = PAPER_CONSTANT
    name: str = "constant"

    def select(self, ctx: GainContext) -> GainDecision:
        return GainDecision(self.gains, None, 0.0)

    def reset(self) -> None:
        pass


@dataclass
class PaperGains:
    """The paper's receding-horizon gain choice, vectorised over a grid of candidates (see module doc)."""

    n_kx: int = 16
    n_ktheta: int = 16
    horizon_s: float = 1.0
    q: tuple[float, float, float] = (0.01, 0.01, 0.01)
    kx_bounds: tuple[float, float] = PAPER_KX_BOUNDS
    ktheta_bounds: tuple[float, float] = PAPER_KTHETA_BOUNDS
    include: tuple[Gains, ...] = (PAPER_CONSTANT,)
    name: str = "paper"
    _kx: np.ndarray = field(init=False, repr=False)
    _kt: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        kx, kt = np.meshgrid(np.linspace(*self.kx_bounds, self.n_kx), np.linspace(*self.ktheta_bounds, self.n_ktheta))
        self._kx = np.concatenate([kx.ravel(), [g.k_x for g in self.include]])
        self._kt = np.concatenate([kt.ravel(), [g.k_theta for g in self.include]])
        self._predictors: dict = {}

    def costs(self, ctx: GainContext) -> np.ndarray:
        """Predicted cost of every candidate (:func:`rhlf.control.predict.paper_costs`, through a kept predictor)."""
        key = (ctx.dt, self.horizon_s, self.q)
        pred = self._predictors.get(key)
        if pred is None:
            if len(self._predictors) > 8:
                self._predictors.clear()
            pred = self._predictors[key] = PaperPredictor(self._kx, self._kt, horizon_s=self.horizon_s, dt=ctx.dt,
                                                          q=self.q)
        return pred.costs(ctx.e, ctx.v_d, ctx.w_d)

    def select(self, ctx: GainContext) -> GainDecision:
        t0 = time.perf_counter()
        j = self.costs(ctx)
        i = int(np.argmin(j))
        return GainDecision(Gains(float(self._kx[i]), float(self._kt[i])), float(j[i]), time.perf_counter() - t0)

    def reset(self) -> None:
        pass


@dataclass
class ScipyPaperGains:
    """The paper's gain problem solved by scipy.optimize (L-BFGS-B, multi-start) instead of a grid."""

    horizon_s: float = 1.0
    q: tuple[float, float, float] = (0.01, 0.01, 0.01)
    starts: tuple[tuple[float, float], ...] = ((0.1, 0.3), (0.255, 0.155), (0.5, 0.3))
    name: str = "scipy"

    def cost(self, k: np.ndarray, ctx: GainContext) -> float:
        """Predicted cost of one gain pair k = (k_x, k_θ)."""
        return float(paper_costs(ctx.e, ctx.v_d, ctx.w_d, np.array([k[0]]), np.array([k[1]]),
                                 horizon_s=self.horizon_s, dt=ctx.dt, q=self.q)[0])

    def select(self, ctx: GainContext) -> GainDecision:
        t0 = time.perf_counter()
        best = None
        for x0 in self.starts:
            res = optimize.minimize(self.cost, np.array(x0), args=(ctx,), method="L-BFGS-B",
                                    bounds=[PAPER_KX_BOUNDS, PAPER_KTHETA_BOUNDS])
            if best is None or res.fun < best.fun:
                best = res
        return GainDecision(Gains(float(best.x[0]), float(best.x[1])), float(best.fun), time.perf_counter() - t0)

    def reset(self) -> None:
        pass


#: Candidate values of the `fast` mode (k_x 1/s, k_y 1/m², k_θ 1/s).
FAST_KX = (0.4, 0.8, 1.5)
FAST_KY = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0)
FAST_KTHETA = (0.5, 1.0, 2.0, 3.5)
#: Damping ratios of the `fast` mode: k_θ = max(k_θ,min, 2 ζ |v_d| √k_y) (see :meth:`FastGains.candidates`).
FAST_ZETA = (0.5, 0.7, 1.0, 1.4, 2.0)
FAST_KTHETA_MIN = 0.3


@dataclass
class FastGains:
    """Receding-horizon choice of (k_x, k_y, k_θ) for the `fast` law (see the module doc)."""

    limits: Limits = P3DX_LIMITS
    horizon_s: float = 2.0
    weights: SampledCost = SampledCost()
    kx_values: tuple[float, ...] = FAST_KX
    ky_values: tuple[float, ...] = FAST_KY
    ktheta_values: tuple[float, ...] = FAST_KTHETA
    zeta_values: tuple[float, ...] | None = None
    ktheta_min: float = FAST_KTHETA_MIN
    step_s: float | None = None
    predict_leader: bool = True
    team_prediction: bool = False
    lyapunov_rule: bool = True
    error_noise: tuple[float, float] = (0.0, 0.0)
    noise_weights: tuple[float, float, float] = (30.0, 30.0, 30.0)
    noise_transient: bool = True
    backend: str = "auto"
    name: str = "fast"
    _grid: np.ndarray = field(init=False, repr=False)
    _ky: float | None = field(default=None, init=False, repr=False)
    _v_ref: float = field(default=math.inf, init=False, repr=False)

    def __post_init__(self) -> None:
        third = self.ktheta_values if self.zeta_values is None else self.zeta_values
        self._grid = np.array(list(itertools.product(self.kx_values, self.ky_values, third)), float).T
        self._candidate_ky = self._grid[1]
        self._noise_cache: dict[tuple[float, float], tuple] = {}
        # kept between decisions (speed only): predictors with their buffers, the times of the periods, the
        # noise ball of the Lyapunov rule and the weighted noise costs
        self._predictors: dict = {}
        self._tau: dict = {}
        self._ball: tuple | None = None
        if resolve_backend(self.backend) == "numba":
            predict_jit.kernel()                      # compiled (or loaded from numba's cache) now, not mid-run

    def candidates(self, v_d: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Candidate (k_x, k_y, k_θ) arrays at desired speed v_d (m/s).

        With ``zeta_values`` set, k_θ is tied to k_y through the damping ratio ζ of the linearised e_y–e_θ
        pair s² + k_θ s + k_y v_d² (k_θ = 2ζ|v_d|√k_y, at least ``ktheta_min``), so every candidate is a
        well-damped pair whatever v_d; otherwise k_θ takes the fixed ``ktheta_values``.
        """
        kx, ky, third = self._grid
        if self.zeta_values is None:
            return kx, ky, third
        return kx, ky, np.maximum(self.ktheta_min, 2.0 * abs(v_d) * third * np.sqrt(ky))

    def reset(self) -> None:
        self._ky, self._v_ref = None, math.inf

    def pred_dt(self, dt: float) -> float:
        """Prediction step (s): ``step_s`` if set (coarser than the sampling period is cheaper), else dt."""
        return self.step_s or dt

    def horizon_steps(self, dt: float) -> int:
        """Number of prediction steps in the horizon."""
        return int(round(self.horizon_s / self.pred_dt(dt)))

    def desired_sequence(self, ctx: GainContext) -> tuple[np.ndarray, np.ndarray]:
        """Predicted v_d, ω_d per period over the horizon (m/s, rad/s), extrapolated from their rates."""
        n = self.horizon_steps(ctx.dt)
        if not self.predict_leader:
            return np.full(n, ctx.v_d), np.full(n, ctx.w_d)
        pdt = self.pred_dt(ctx.dt)
        tau = self._tau.get((n, pdt))
        if tau is None:
            tau = self._tau[(n, pdt)] = (np.arange(n) + 0.5) * pdt
        vmax = self.limits.v_max
        vd = ctx.vd_rate * tau
        vd += ctx.v_d
        np.maximum(vd, -vmax, out=vd)                    # = np.clip, without its Python wrapper
        np.minimum(vd, vmax, out=vd)
        wd = ctx.wd_rate * tau
        wd += ctx.w_d
        return vd, wd

    def admissible(self, ctx: GainContext) -> np.ndarray:
        """Mask of candidates allowed by the Lyapunov rule (all, after a relation change).

        Multiple-Lyapunov-function argument: let V_ref be V_{k_y}(e) when k_y was last set. A new k_y' is allowed
        only if V_{k_y'}(e) ≤ max(V_{k_y}(e), V_ref): the switch never raises V at the switching instant, and
        a lower k_y (which raises e_θ²/(2k_y)) may only spend what V has fallen since the last switch. Between
        switches V̇ = −k_x e_x² − (k_θ/k_y) e_θ² ≤ 0 (unsaturated, feasible desired motion), so V along the
        switched closed loop never exceeds its value at the start of the relation. With ``error_noise`` set the
        bound grows by the V of a noise-sized error: inside that ball only boundedness can be claimed anyway.
        """
        mask = self._admissible(ctx)
        return np.ones(self._candidate_ky.shape, bool) if mask is None else mask

    def _admissible(self, ctx: GainContext) -> np.ndarray | None:
        """:meth:`admissible`, with None for "all"."""
        ky = self._candidate_ky
        if self._ky is None or ctx.relation_changed or not self.lyapunov_rule:
            return None
        sq = 0.5 * (ctx.e[0] ** 2 + ctx.e[1] ** 2)
        bound = max(sq + 0.5 * ctx.e[2] ** 2 / self._ky, self._v_ref)
        noise = self._noise(ctx)
        if self._ball is None or self._ball[0] != noise:
            se, st = noise
            ball = se * se + 0.5 * st * st / ky       # V of a noise-sized error: inside it only boundedness counts
            self._ball = (noise, ball if ball.any() else 0.0, {})
        _, ball, same = self._ball
        keep = same.get(self._ky)
        if keep is None:
            keep = same[self._ky] = ky == self._ky
        return keep | (sq + 0.5 * ctx.e[2] ** 2 / ky <= bound + ball)

    def _predictor(self, dt: float, n: int) -> SampledPredictor:
        """The kept predictor for prediction step dt (s) and n periods."""
        key = (dt, n, self.limits, self.weights)
        pred = self._predictors.get(key)
        if pred is None:
            if len(self._predictors) > 8:
                self._predictors.clear()
            kx, ky, kt = self._grid
            pred = self._predictors[key] = SampledPredictor(kx, ky, kt, n, dt=dt, limits=self.limits,
                                                            weights=self.weights, backend=self.backend)
        return pred

    def costs(self, ctx: GainContext) -> np.ndarray:
        """Predicted cost of every candidate (inf where not admissible)."""
        inc = None
        n = self.horizon_steps(ctx.dt)
        if ctx.path is not None and len(ctx.path[0]) == n:
            vd, wd, inc = ctx.path
        else:
            vd, wd = self.desired_sequence(ctx)
        kx, ky, kt = self.candidates(ctx.v_d)
        dt = self.pred_dt(ctx.dt)
        if len(vd) == n and len(wd) == n and (inc is None or len(inc) == n):
            j = self._predictor(dt, n).costs(ctx.e, vd, wd, v_prev=ctx.v_prev, w_prev=ctx.w_prev, increments=inc,
                                             k_theta=None if self.zeta_values is None else kt)
        else:
            j = sampled_costs(ctx.e, vd, wd, kx, ky, kt, dt=dt, limits=self.limits, v_prev=ctx.v_prev,
                              w_prev=ctx.w_prev, weights=self.weights, increments=inc, backend=self.backend)
        noise = self._noise(ctx)
        if noise != (0.0, 0.0):
            share = 1.0 if ctx.error_noise is None else self.noise_share(ctx.e, noise)
            j = j + share * self.noise_cost(kx, ky, kt, ctx.v_d, ctx.dt, noise)
        mask = self._admissible(ctx)
        return j if mask is None else np.where(mask, j, np.inf)

    def _noise(self, ctx: GainContext) -> tuple[float, float]:
        """The error noise (σ m, σ rad) to weigh: the context's (from covariances) if given, else ``error_noise``;
        rounded to 0.1 mm and 0.01° so that the Lyapunov ball is kept between samples."""
        if ctx.error_noise is None:
            return self.error_noise
        return round(ctx.error_noise[0], 4), round(ctx.error_noise[1], 4)

    def noise_share(self, e: np.ndarray, noise: tuple[float, float]) -> float:
        """Weight in [0, 1] of :meth:`noise_cost` at error e (m, m, rad) with error noise (σ m, σ rad).

        The noise cost is stationary: what gains cost while they are kept, in the formation. Far from it they
        are replaced within the horizon as the error falls, so their stationary noise cost is not paid, and
        weighing it in full there picks gentle gains that leave a large e_θ to decay slowly. With
        ``noise_transient`` the term is weighed by 1 / (1 + (‖e‖² / v_n)²), v_n = 2σ_e² + σ_θ² the expected
        square of the error's noise: about 1 where the error is noise-sized, falling with (v_n/‖e‖²)² beyond.
        (A share falling only as v_n/‖e‖² lets single noise spikes of the measured error pick high gains.)
        It is applied where the noise comes from the poses' covariances (the context's ``error_noise``): the
        follower then filters the poses, so its measured error is smooth enough to judge its size. A configured
        ``error_noise`` is for raw estimates, whose measured error is as noisy as v_n itself (the share would
        follow the noise: steady RMS ‖e‖ 0.020 against 0.017 on `switch` R2), so there the term counts in full.
        """
        if not self.noise_transient:
            return 1.0
        se, st = noise
        ratio = float(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]) / (2.0 * se * se + st * st)
        return 1.0 / (1.0 + ratio * ratio)

    def noise_cost(self, kx: np.ndarray, ky: np.ndarray, kt: np.ndarray, v_d: float, dt: float,
                   noise: tuple[float, float] | None = None) -> np.ndarray:
        """Expected extra cost of each candidate from noise in the measured error (``noise``, default
        ``error_noise``: σ m, σ rad).

        The stationary variances of the linearised sampled loop driven by that noise
        (:func:`rhlf.control.predict.noise_covariance`), weighted by ``noise_weights``. High gains amplify the noise
        into e_θ, a low k_y lets e_y wander: near the formation this term decides, far from it the predicted
        convergence does. The variances are linear in σ², so the weighted costs of unit noise on the position and
        on the heading are kept per v_d (mm/s) and combined. With no noise anywhere (the default) it is not used.
        """
        se, st = self.error_noise if noise is None else noise
        key = (round(v_d, 3), dt)
        hit = self._noise_cache.get(key) if self.zeta_values is None else None
        if hit is None or hit[0] != self.noise_weights:
            w = np.asarray(self.noise_weights)
            hit = (self.noise_weights, noise_covariance(kx, ky, kt, v_d, dt, 1.0, 0.0) @ w,
                   noise_covariance(kx, ky, kt, v_d, dt, 0.0, 1.0) @ w)
            if self.zeta_values is None:
                if len(self._noise_cache) > 256:
                    self._noise_cache.clear()
                self._noise_cache[key] = hit
        out = (se * se) * hit[1] if se else np.zeros_like(hit[1])
        return out + (st * st) * hit[2] if st else out

    def select(self, ctx: GainContext) -> GainDecision:
        t0 = time.perf_counter()
        j = self.costs(ctx)
        i = int(np.argmin(j))
        kx, ky, kt = (float(a[i]) for a in self.candidates(ctx.v_d))
        if ky != self._ky or ctx.relation_changed:
            self._ky, self._v_ref = ky, lyapunov(ctx.e, ky)
        return GainDecision(Gains(kx, kt, ky), float(j[i]), time.perf_counter() - t0)


GAIN_MODES = ("constant", "paper", "fast")


def make_gain_policy(mode: str, limits: Limits = P3DX_LIMITS, **options) -> GainPolicy:
    """A fresh gain policy for one follower: ``constant`` | ``paper`` | ``fast`` | ``scipy``.

    ``options`` go to the policy's constructor (e.g. ``gains=Gains(...)`` for constant).
    """
    if mode == "constant":
        return ConstantGains(**options)
    if mode == "paper":
        return PaperGains(**options)
    if mode == "fast":
        return FastGains(limits=limits, **options)
    if mode == "scipy":
        return ScipyPaperGains(**options)
    raise ValueError(f"unknown gain mode {mode!r}; choose one of {GAIN_MODES + ('scipy',)}")
