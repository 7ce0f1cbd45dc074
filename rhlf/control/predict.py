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

A gain policy that decides every sample keeps a :class:`PaperPredictor` or :class:`SampledPredictor` (the
same predictions, with the per-candidate constants and work buffers made once; see the note on speed below).
Both compute the costs defined, plainly and slowly, by :mod:`rhlf.control.reference`, to rounding.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rhlf.control import predict_jit, reference
from rhlf.control.law import Limits


def _sinc(x: np.ndarray) -> np.ndarray:
    """sin(x)/x elementwise with 1 at 0 (exact: sin(x)/x rounds to 1 for any tiny non-zero x)."""
    return np.divide(np.sin(x), x, out=np.ones_like(x), where=x != 0.0)


def _sinc_into(x: np.ndarray, sin_x: np.ndarray, out: np.ndarray, mask: np.ndarray, exact: bool) -> None:
    """``out`` = sin(x)/x from ``sin_x``, written in place. ``exact``: 1 where x is 0 (``mask`` is scratch);
    otherwise the plain quotient (faster; the caller knows x is never 0)."""
    if exact:
        np.not_equal(x, 0.0, mask)
        out.fill(1.0)
        np.divide(sin_x, x, out, where=mask)
    else:
        np.divide(sin_x, x, out)


try:                                    # the clip ufunc itself: np.clip's Python wrapper costs more than the work
    from numpy._core.umath import clip as _clip
except ImportError:                     # pragma: no cover - numpy < 2
    try:
        from numpy.core.umath import clip as _clip
    except ImportError:
        def _clip(x, lo, hi, out):
            np.maximum(x, lo, out=out)
            return np.minimum(out, hi, out=out)

# Speed (both predictors). A decision is a fixed sequence of numpy calls on arrays of a few hundred elements, so
# its time is the number of calls times their overhead (0.25-0.6 us each), not arithmetic. The predictor classes
# below therefore keep everything that depends only on the candidates (gain products, limits, buffers, views)
# between decisions, write every result into preallocated buffers (out given by position), store the
# trajectory in history arrays so the running cost is summed once at the end, and take sin(x)/x as a plain
# division: 0/0 only arises where an angle is exactly zero (sin is computed from the angle itself), and then
# the floating-point 'invalid' flag stops the prediction, which is redone with the exact limit (rare: a
# straight start, a turn rate clipped to exactly zero).


class PaperPredictor:
    """:func:`paper_costs` for one candidate set, horizon, step and weights, kept between decisions.

    The constants of eq. (8) per candidate and the work buffers are made once; :meth:`costs` then gives the
    same numbers as :func:`paper_costs` (the same operations in the same order). One instance per user:
    its buffers make it unsafe to share between threads.
    """

    def __init__(self, k_x: np.ndarray, k_theta: np.ndarray, *, horizon_s: float = 1.0, dt: float = 0.1,
                 q=(0.01, 0.01, 0.01)) -> None:
        kx, kt = np.broadcast_arrays(np.asarray(k_x, float), np.asarray(k_theta, float))
        self.shape = kx.shape
        kx, kt = np.array(kx, float).ravel(), np.array(kt, float).ravel()
        n = kx.size
        self.dt = dt
        self.steps = int(round(horizon_s / dt))
        self.q = tuple(qi * dt for qi in q)
        self._decay_x, self._decay_t, self._hkt = 1.0 - dt * kx, 1.0 - dt * kt, dt * kt
        self._m = m = max(self.steps - 1, 0)              # Euler steps after the first, common one
        self._hist = np.empty((m + 1, 3, n))              # error after steps 1 .. m + 1
        self._rows = [tuple(h) for h in self._hist]
        self._buf = tuple(np.empty(n) for _ in range(11))
        self._mask = np.empty(n, bool)

    def costs(self, e0, v_d: float, w_d: float) -> np.ndarray:
        """Predicted cost of every candidate from error e0 (m, m, rad) with v_d, ω_d (m/s, rad/s) held."""
        try:
            with np.errstate(invalid="raise"):
                j = self._costs(e0, v_d, w_d, False)
        except FloatingPointError:                        # 0/0 in sin(x)/x, x = e_θ exactly 0: redo with sinc(0) = 1
            j = self._costs(e0, v_d, w_d, True)
        return j.reshape(self.shape)

    def _costs(self, e0, v_d, w_d, exact_sinc: bool) -> np.ndarray:
        multiply, add, subtract, sin = np.multiply, np.add, np.subtract, np.sin
        dt = self.dt
        e0x, e0y, e0t = float(e0[0]), float(e0[1]), float(e0[2])
        qx, qy, qt = self.q
        cost0 = qx * e0x * e0x + qy * e0y * e0y + qt * e0t * e0t      # same for every candidate
        hvd, hwd = dt * v_d, dt * w_d
        decay_x, decay_t, hkt = self._decay_x, self._decay_t, self._hkt
        s, se, c1, corr, h1, h2, hw, t1, t2, hvdv, hwdv = self._buf
        hvdv.fill(hvd)
        hwdv.fill(hwd)
        # first Euler step from the common initial error: scalar sin and sinc
        s0 = np.sin(e0t)
        corr0 = hvd * e0y * (s0 / e0t if e0t != 0.0 else 1.0)
        ex, ey, eth = self._rows[0]
        multiply(hkt, e0t, h1)
        add(h1, hwd, h2)
        add(h2, corr0, hw)
        multiply(decay_x, e0x, t1)
        multiply(hw, e0y, t2)
        add(t1, t2, ex)
        multiply(hw, e0x, t1)
        subtract(e0y + hvd * s0, t1, ey)
        multiply(decay_t, e0t, t1)
        subtract(t1, corr0, eth)
        # (every operation writes a buffer that is not one of its inputs: in place is slower for small arrays)
        for nx, ny, nt in self._rows[1:]:
            sin(eth, s)
            _sinc_into(eth, s, se, self._mask, exact_sinc)
            multiply(ey, hvdv, c1)
            multiply(c1, se, corr)                         # h·v_d·e_y·sinc(e_θ)
            multiply(hkt, eth, h1)
            add(h1, corr, h2)
            add(h2, hwdv, hw)                              # h·ω
            multiply(ex, decay_x, t1)
            multiply(ey, hw, t2)
            add(t1, t2, nx)
            multiply(s, hvdv, t1)
            add(ey, t1, t2)
            multiply(ex, hw, t1)
            subtract(t2, t1, ny)
            multiply(eth, decay_t, t1)
            subtract(t1, corr, nt)
            ex, ey, eth = nx, ny, nt
        run = self._hist[:self._m]
        sx, sy, st = np.add.reduce(run * run, axis=0)      # Σ e² over the steps, in order
        j = cost0 + qx * sx
        j += qy * sy
        j += qt * st
        term = ex * ex
        term += ey * ey
        term += eth * eth
        j += 0.5 * term
        return j


def paper_costs(e0, v_d: float, w_d: float, k_x: np.ndarray, k_theta: np.ndarray, *, horizon_s: float = 1.0,
                dt: float = 0.1, q=(0.01, 0.01, 0.01)) -> np.ndarray:
    """Predicted cost of eqs. (13)–(15) for candidate gains (arrays of one shape) along eq. (8).

    :param e0: current error (m, m, rad).
    :param v_d, w_d: desired velocities (m/s, rad/s), held over the horizon.
    :param horizon_s: T (s); ``dt``: Euler step (s); ``q``: running weights (q_x, q_y, q_θ).

    Repeated decisions over one candidate set are cheaper through a kept :class:`PaperPredictor`.
    """
    return PaperPredictor(k_x, k_theta, horizon_s=horizon_s, dt=dt, q=q).costs(e0, v_d, w_d)


@dataclass(frozen=True)
class SampledCost:
    """Weights of :func:`sampled_costs` on (e_x², e_y², e_θ²): running ``q`` (per second), terminal ``p``.

    With ``cost_to_go`` the terminal cost is instead each candidate's own infinite-horizon cost-to-go
    under the running weights (see :func:`cost_to_go`), which removes the myopia of a short horizon.

    The defaults weigh e_y most (it is the error a unicycle removes slowest) and e_x three times e_θ: with e_x
    weighed as e_θ is, a follower that has to fall back along its leader's path (the switch to a column) closed
    that gap last, the sequential phase of `switch` settling in 13.2 s instead of 8.1 s.
    """

    q: tuple[float, float, float] = (3.0, 8.0, 0.25)
    p: tuple[float, float, float] = (3.0, 16.0, 0.5)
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



def _desired_motion(vd_seq: np.ndarray, wd_seq: np.ndarray, dt: float, increments: np.ndarray | None):
    """The desired posture's motion over each period in its own frame at the period's start: (Δx, Δy, Δθ) arrays
    (m, m, rad), the given ``increments`` (N, 3) or else arcs of (v_d, ω_d) held for dt (s)."""
    if increments is not None:
        inc = np.asarray(increments, float)
        return inc[:, 0], inc[:, 1], inc[:, 2]
    hd = wd_seq * (0.5 * dt)
    sh = np.sin(hd)
    ld = vd_seq * dt * np.divide(sh, hd, out=np.ones_like(hd), where=hd != 0.0)     # chord: v dt sinc(hd)
    return ld * np.cos(hd), ld * sh, wd_seq * dt


BACKENDS = ("auto", "numpy", "numba", "reference")


def resolve_backend(backend: str) -> str:
    """``numba`` where asked for or (``auto``) installed, else ``numpy``; ``reference`` is the plain and slow
    definition of :mod:`rhlf.control.reference`, for checking the others."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown prediction backend {backend!r}; choose one of {BACKENDS}")
    if backend == "numba" and not predict_jit.AVAILABLE:
        raise ValueError("prediction backend 'numba' needs numba (pip install 'aria-link-rhlf[speed]')")
    if backend == "auto":
        return "numba" if predict_jit.AVAILABLE else "numpy"
    return backend


class SampledPredictor:
    """:func:`sampled_costs` for one candidate set, horizon length, step, limits and weights, kept between decisions.

    Everything that depends only on the candidates (gains, limits, step) and the work buffers are made once.
    The position error (e_x, e_y) is carried as one complex number z per candidate, so the desired posture's
    motion, the robot's chord and the rotation of the frame are three complex products instead of a dozen real
    operations: with u = e^{i e_θ} and w = e^{−ih} (h = ω·dt/2), z' = w·(w·(z + u·a_d) − chord). This
    reassociates a few sums, so results agree with the real-arithmetic form to rounding (about 1e-13 relative
    where the loop is stable); everything else is computed in the same order as written there.
    One instance per user: its buffers make it unsafe to share between threads.
    """

    def __init__(self, k_x: np.ndarray, k_y: np.ndarray, k_theta: np.ndarray, n_steps: int, *, dt: float = 0.1,
                 limits: Limits | None = None, weights: SampledCost = SampledCost(), backend: str = "auto") -> None:
        kx, ky, kt = np.broadcast_arrays(np.asarray(k_x, float), np.asarray(k_y, float), np.asarray(k_theta, float))
        self.shape = kx.shape
        self._kx, self._ky, self._kt = (np.array(a, float).ravel() for a in (kx, ky, kt))
        n, c = int(n_steps), self._kx.size
        self.n_steps, self.dt, self.limits, self.weights = n, dt, limits, weights
        self.backend = resolve_backend(backend)
        if self.backend == "reference":
            return
        if self.backend == "numba":
            self._kernel = predict_jit.kernel()
            self._klim = predict_jit.kernel_inputs(limits, dt)
            self._kq, self._kp = np.array(self._q_dt(weights, dt)), np.array(weights.p, float)
            self._kout, self._kend = np.empty(c), np.empty((c, 3))
            return
        self._zh = np.empty((n + 1, c), complex)          # e_x + i e_y at the start of each period and at the end
        self._th = np.empty((n + 1, c))                   # e_θ likewise
        self._u, self._w, self._y = (np.empty(c, complex) for _ in range(3))
        self._buf = tuple(np.empty(c) for _ in range(9))
        self._mask = np.empty(c, bool)
        self._vw = (np.empty((2, c)), np.empty((2, c)))   # (v, ω) of this period and of the one before
        self._vwrows = tuple((b, b[0], b[1]) for b in self._vw)
        self._lo, self._hi, self._h2 = np.empty((2, c)), np.empty((2, c)), np.empty((2, c))
        self._ht = np.empty((2, c))
        self._ht[0], self._ht[1] = dt, -0.5 * dt          # (v, ω)·_ht = (v·dt, −h)
        if limits is not None:
            self._dv = np.empty((2, c))
            self._dv[0], self._dv[1] = limits.a_max * dt, limits.alpha_max * dt
            self._lim = np.empty((2, c))
            self._lim[0], self._lim[1] = limits.v_max, limits.w_max
            self._nlim = -self._lim
        # per period, for every candidate: (k_x, k_y·v_d) pairs, to multiply (e_x, e_y) with in one operation;
        # v_d, ω_d, Δθ_d; a_d (the desired posture's motion)
        self._kk = np.empty((n, c, 2))
        self._kk[..., 0] = self._kx
        self._kyv = self._kk[..., 1]
        self._rtab, self._rsrc = np.empty((3, n, c)), np.empty((3, n, 1))
        self._ad, self._adsrc = np.empty((n, c), complex), np.empty((n, 1), complex)
        zh, th = self._zh, self._th
        vd, wd, dth = self._rtab
        zf = zh.view(float)                                # (e_x, e_y) pairs as reals
        self._steps = [(zh[k], zf[k], th[k], zh[k + 1], th[k + 1], self._kk[k].reshape(-1), vd[k], wd[k], dth[k],
                        self._ad[k]) for k in range(n)]
        self._kxey = np.empty(2 * c)                       # (k_x e_x, k_y v_d e_y) pairs

        # the running and terminal weights of every period, on (e_x, e_y) pairs and on e_θ
        self._q = self._q_dt(weights, dt)
        self._wxy = np.empty((n + 1, c, 2))
        self._wxy[:n] = self._q[:2]
        self._wxy[n] = weights.p[:2]
        self._wth = np.empty((n + 1, c))
        self._wth[:n] = self._q[2]
        self._wth[n] = weights.p[2]
        self._safe = 0
        self._sinc0 = 1.0

    @staticmethod
    def _q_dt(weights: SampledCost, dt: float) -> tuple[float, float, float]:
        """The running weights of one period."""
        return tuple(qi * dt for qi in weights.q)

    def costs(self, e0, vd_seq: np.ndarray, wd_seq: np.ndarray, *, v_prev: float = 0.0, w_prev: float = 0.0,
              increments: np.ndarray | None = None, k_theta: np.ndarray | None = None,
              vd_last: float | None = None) -> np.ndarray:
        """Predicted cost of every candidate (see :func:`sampled_costs` for the arguments).

        ``vd_seq``, ``wd_seq`` (and ``increments``) have ``n_steps`` entries; ``k_theta`` (optional) replaces
        the candidates' k_θ; ``vd_last``: v_d for the cost-to-go (default: the last of ``vd_seq``).
        """
        vd_seq, wd_seq = np.asarray(vd_seq, float), np.asarray(wd_seq, float)
        n, dt = self.n_steps, self.dt
        if len(vd_seq) != n or len(wd_seq) != n or (increments is not None and len(increments) != n):
            raise ValueError(f"this predictor covers {n} periods")
        if k_theta is not None:
            np.copyto(self._kt, np.broadcast_to(np.asarray(k_theta, float), self.shape).ravel())
        if self.weights.cost_to_go and vd_last is None:
            vd_last = float(vd_seq[-1])
        if self.backend == "numba":
            return self._costs_compiled(e0, vd_seq, wd_seq, v_prev, w_prev, increments, vd_last)
        if self.backend == "reference":
            return self._costs_reference(e0, vd_seq, wd_seq, v_prev, w_prev, increments, vd_last)
        np.multiply(vd_seq[:, None], self._ky, self._kyv)   # k_y·v_d (into the (k_x, k_y v_d) pairs)
        rsrc, ad = self._rsrc[..., 0], self._adsrc[:, 0]
        rsrc[0] = vd_seq
        rsrc[1] = wd_seq
        ad.real, ad.imag, rsrc[2] = _desired_motion(vd_seq, wd_seq, dt, increments)
        self._rtab[...] = self._rsrc                      # one broadcast each over the candidates
        self._ad[...] = self._adsrc
        lim = self.limits
        fast = lim is not None and abs(v_prev) <= lim.v_max and abs(w_prev) <= lim.w_max
        if fast:
            # while the acceleration window cannot reach the velocity limits, clipping to them changes nothing
            dv, dw = lim.a_max * dt, lim.alpha_max * dt
            room = min((lim.v_max - abs(v_prev)) / dv if dv > 0 else math.inf,
                       (lim.w_max - abs(w_prev)) / dw if dw > 0 else math.inf)
            self._safe = min(n, max(int(min(room, n + 1) * (1.0 - 1e-9)) - 1, 0))
        try:
            with np.errstate(invalid="raise"):
                j = self._costs(e0, v_prev, w_prev, vd_last, fast, False)
        except FloatingPointError:                        # 0/0 in sin(x)/x, an angle exactly 0 after the first
            j = self._costs(e0, v_prev, w_prev, vd_last, False, True)   # period: redo with sinc(0) = 1
        return j.reshape(self.shape)

    def _costs_compiled(self, e0, vd_seq, wd_seq, v_prev, w_prev, increments, vd_last) -> np.ndarray:
        """:meth:`costs` by the compiled kernel of :mod:`rhlf.control.predict_jit`."""
        dt = self.dt
        adx, ady, dth = (np.ascontiguousarray(a) for a in _desired_motion(vd_seq, wd_seq, dt, increments))
        e = np.array([float(e0[0]), float(e0[1]), float(e0[2])])
        ctg = self.weights.cost_to_go
        out, end = self._kout, self._kend
        self._kernel(self._kx, self._ky, self._kt, e, float(v_prev), float(w_prev), np.ascontiguousarray(vd_seq),
                     np.ascontiguousarray(wd_seq), adx, ady, dth, dt, self._klim, self._kq, self._kp, not ctg,
                     out, end)
        cost = out.copy()
        if ctg:
            cost += cost_to_go(end[:, 0], end[:, 1], end[:, 2], self._kx, self._ky, self._kt, vd_last,
                               self.weights.q, self.weights.vd_floor)
        return cost.reshape(self.shape)

    def _costs_reference(self, e0, vd_seq, wd_seq, v_prev, w_prev, increments, vd_last) -> np.ndarray:
        """:meth:`costs` by the plain definition of :mod:`rhlf.control.reference`."""
        w = self.weights
        kx, ky, kt = (a.reshape(self.shape) for a in (self._kx, self._ky, self._kt))
        cost, end = reference.sampled_costs(e0, vd_seq, wd_seq, kx, ky, kt, dt=self.dt, limits=self.limits,
                                            v_prev=v_prev, w_prev=w_prev, q=w.q, p=None if w.cost_to_go else w.p,
                                            increments=increments)
        if w.cost_to_go:
            cost = cost + cost_to_go(end[0], end[1], end[2], kx, ky, kt, vd_last, w.q, w.vd_floor)
        return cost

    def _costs(self, e0, v_prev, w_prev, vd_last, fast: bool, exact_sinc: bool) -> np.ndarray:
        zh, th = self._zh, self._th
        e0t = float(e0[2])
        zh[0].fill(complex(float(e0[0]), float(e0[1])))
        th[0].fill(e0t)
        s0 = math.sin(e0t)
        self._u.fill(complex(math.cos(e0t), s0))           # the common first period: scalar sin, cos and sinc
        self._sinc0 = s0 / e0t if e0t != 0.0 else 1.0
        _, vwp_v, vwp_w = self._vwrows[1]
        vwp_v.fill(float(v_prev))
        vwp_w.fill(float(w_prev))
        self._run(exact_sinc, self._safe if fast else 0)
        n = self.n_steps
        rows = n if self.weights.cost_to_go else n + 1    # the terminal cost is one more weighted row
        xy = zh[:rows].view(float).reshape(rows, -1, 2)   # (e_x, e_y) pairs
        run = self._wxy[:rows] * xy
        run *= xy
        run = np.add(run[..., 0], run[..., 1])
        eth = th[:rows]
        tmp = self._wth[:rows] * eth
        tmp *= eth
        run += tmp
        cost = np.add.reduce(run, axis=0)                  # Σ over the periods, in order
        if self.weights.cost_to_go:
            cost += cost_to_go(zh[n].real, zh[n].imag, th[n], self._kx, self._ky, self._kt, vd_last,
                               self.weights.q, self.weights.vd_floor)
        return cost

    def _run(self, exact_sinc: bool, safe: int) -> None:
        """The periods: law, saturation (acceleration window around the previous command, velocity limits from
        period ``safe`` on; before it the window cannot reach them), held command along exact arcs.
        ``exact_sinc``: sin(x)/x with the exact limit 1 at x = 0 (slower; see the note on speed above)."""
        multiply, add, subtract, cos, sin, clip = np.multiply, np.add, np.subtract, np.cos, np.sin, _clip
        kt, ht = self._kt, self._ht
        se, t1, t3, t4, t5, t6, t7, sh, ch = self._buf
        mask = self._mask
        u, w, y = self._u, self._w, self._y
        ur, ui, wr, wi, yr = u.real, u.imag, w.real, w.imag, y.real
        h2, lo, hi = self._h2, self._lo, self._hi
        vdt, mh = h2
        (vw, vw_v, vw_w), (vwp, vwp_v, vwp_w) = self._vwrows
        sat = self.limits is not None
        if sat:
            dv, lim, nlim = self._dv, self._lim, self._nlim
        kxey = self._kxey
        kxex, kyey = kxey[0::2], kxey[1::2]
        se.fill(self._sinc0)
        for k, (z, zf, eth, nz, neth, kk, vd, wd, dth, ad) in enumerate(self._steps):
            if k:
                cos(eth, ur)
                sin(eth, ui)
                _sinc_into(eth, ui, se, mask, exact_sinc)
            multiply(zf, kk, kxey)                         # (k_x e_x, k_y v_d e_y)
            multiply(kyey, se, t4)                         # k_y v_d e_y sinc(e_θ)
            multiply(kt, eth, t3)
            add(wd, t3, t7)
            add(t7, t4, vw_w)                              # ω = ω_d + k_θ e_θ + k_y v_d e_y sinc(e_θ)
            multiply(vd, ur, t1)
            add(t1, kxex, vw_v)                            # v = v_d cos e_θ + k_x e_x
            if sat:                                        # the window [prev − dv, prev + dv], then the limits:
                subtract(vwp, dv, lo)                      # clip(clip(x, lo, hi), −lim, lim) is
                add(vwp, dv, hi)                           # clip(x, clip(lo, −lim, lim), clip(hi, −lim, lim))
                if k >= safe:
                    clip(lo, nlim, lim, lo)
                    clip(hi, nlim, lim, hi)
                clip(vw, lo, hi, vw)
                vw, vw_v, vw_w, vwp, vwp_v, vwp_w = vwp, vwp_v, vwp_w, vw, vw_v, vw_w
                multiply(vwp, ht, h2)                      # (v·dt, −h)
            else:
                multiply(vw, ht, h2)
            cos(mh, wr)
            sin(mh, wi)
            _sinc_into(mh, wi, sh, mask, exact_sinc)
            multiply(vdt, sh, ch)                          # chord v·dt·sinc(h)
            multiply(u, ad, y)
            add(y, z, y)
            multiply(y, w, y)
            subtract(yr, ch, yr)
            multiply(y, w, nz)                             # z' = w·(w·(z + u·a_d) − chord)
            add(mh, mh, t5)
            add(dth, t5, t6)
            add(eth, t6, neth)                             # e_θ + (Δθ_d − 2h)


def sampled_costs(e0, vd_seq: np.ndarray, wd_seq: np.ndarray, k_x: np.ndarray, k_y: np.ndarray,
                  k_theta: np.ndarray, *, dt: float = 0.1, limits: Limits | None = None, v_prev: float = 0.0,
                  w_prev: float = 0.0, weights: SampledCost = SampledCost(),
                  increments: np.ndarray | None = None, backend: str = "auto") -> np.ndarray:
    """Predicted cost of the sampled, saturated closed loop for candidate gains (arrays of one shape).

    :param e0: current error (m, m, rad).
    :param vd_seq, wd_seq: desired velocities (m/s, rad/s) for each of the horizon's periods.
    :param dt: sampling period (s); the horizon is ``len(vd_seq) * dt``.
    :param limits: saturation applied to the predicted commands (None: none).
    :param v_prev, w_prev: command applied over the last period (m/s, rad/s), for the acceleration limits.
    :param increments: optional (N, 3) motion of the desired posture over each period, in its own frame at
        the start of the period (m, m, rad), e.g. from a prediction of the leaders; default: arcs of
        (v_d, ω_d).
    :param backend: ``numba`` (the compiled kernel of :mod:`rhlf.control.predict_jit`), ``numpy``, or ``auto``: numba
        where installed.

    Repeated decisions over one candidate set are cheaper through a kept :class:`SampledPredictor`.
    """
    vd_seq, wd_seq = np.asarray(vd_seq, float), np.asarray(wd_seq, float)
    if increments is None and len(vd_seq) != len(wd_seq):
        raise ValueError(f"vd_seq and wd_seq differ in length ({len(vd_seq)}, {len(wd_seq)})")
    n = min(len(vd_seq), len(wd_seq), len(increments) if increments is not None else len(vd_seq))
    pred = SampledPredictor(k_x, k_y, k_theta, n, dt=dt, limits=limits, weights=weights, backend=backend)
    inc = None if increments is None else np.asarray(increments, float)[:n]
    # the periods are the shortest of the sequences; v_d of the last given one sets the cost-to-go
    return pred.costs(e0, vd_seq[:n], wd_seq[:n], v_prev=v_prev, w_prev=w_prev, increments=inc,
                      vd_last=float(vd_seq[-1]) if weights.cost_to_go else None)


def noise_covariance(k_x: np.ndarray, k_y: np.ndarray, k_theta: np.ndarray, v_d: float, dt: float,
                     sigma_e: float, sigma_theta: float) -> np.ndarray:
    """Stationary variances (…, 3) of (e_x, e_y, e_θ) caused by noise in the measured error, per candidate.

    The controller sees e + n with n white, std ``sigma_e`` (m) on e_x and e_y and ``sigma_theta`` (rad) on e_θ
    (pose-estimate noise of the robot and its leaders). Linearised on a straight line and sampled at dt with the
    command held: e_x ← (1 − k_x dt) e_x − k_x dt n_x, and for z = (e_y, e_θ), z ← A z + B n with
    A = I + F dt + (F dt)²/2, F = [[0, v_d], [−k_y v_d, −k_θ]], B = −[[0, 0], [k_y v_d, k_θ]]·dt (applied through
    the first-order hold). The variances solve P = A P Aᵀ + B Σ Bᵀ: for symmetric P = [[p, q], [q, r]] that is
    three linear equations in (p, q, r), solved per candidate by Cramer's rule in a few array operations (no
    LAPACK call, which would release the GIL in the middle of a decision and let other threads delay it).
    Unstable or marginal candidates (the Jury test on A, no eigenvalue computed) get +inf.
    """
    kx, ky, kt = np.broadcast_arrays(np.asarray(k_x, float), np.asarray(k_y, float), np.asarray(k_theta, float))
    shape = kx.shape
    a = 1.0 - kx * dt
    with np.errstate(divide="ignore", invalid="ignore"):
        pxx = np.where(np.abs(a) < 1.0, (kx * dt * sigma_e) ** 2 / (1.0 - a * a), np.inf)
    # A = I + F dt + (F dt)²/2 with F dt = [[0, u], [−g u, −h]], u = v_d dt, g = k_y, h = k_θ dt; the diagonal
    # as 1 − α and 1 − β, so that the differences from 1 below keep their digits when v_d or k_θ dt is small
    u, h = v_d * dt, kt * dt
    gu = ky * u
    alpha = 0.5 * gu * u
    beta = h - 0.5 * (h * h - gu * u)
    a11, a22 = 1.0 - alpha, 1.0 - beta
    a12 = u * (1.0 - 0.5 * h)
    a21 = -gu * (1.0 - 0.5 * h)
    # W = B Σ Bᵀ: only its e_θ row and column are non-zero
    w22 = (gu * sigma_e) ** 2 + (h * sigma_theta) ** 2
    # rows of M (p, q, r) = (0, 0, w22), from P − A P Aᵀ = W
    m00, m01, m02 = alpha * (1.0 + a11), -2.0 * a11 * a12, -a12 * a12
    m10, m11, m12 = -a11 * a21, (alpha + beta - alpha * beta) - a12 * a21, -a12 * a22
    m20, m21, m22 = -a21 * a21, -2.0 * a21 * a22, beta * (1.0 + a22)
    det = m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20) + m02 * (m10 * m21 - m11 * m20)
    out = np.empty(shape + (3,))
    out[..., 0] = pxx
    with np.errstate(divide="ignore", invalid="ignore"):
        out[..., 1] = w22 * (m01 * m12 - m02 * m11) / det
        out[..., 2] = w22 * (m00 * m11 - m01 * m10) / det
    # Schur stability of the 2x2 A (Jury): both eigenvalues inside the unit circle iff |det| < 1, |tr| < 1 + det
    det_a = a11 * a22 - a12 * a21
    stable = (np.abs(det_a) < 1.0) & (np.abs(a11 + a22) < 1.0 + det_a)
    out[..., 1:][~stable] = np.inf
    return out


def closed_loop_commands(e0, vd_seq: np.ndarray, wd_seq: np.ndarray, gains, *, dt: float = 0.1,
                         limits: Limits | None = None, v_prev: float = 0.0, w_prev: float = 0.0,
                         increments: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The commands (v m/s, ω rad/s per period) the sampled, saturated closed loop of one gain set
    (:class:`rhlf.control.law.Gains`) applies over the horizon, by the same prediction as
    :class:`SampledPredictor` (a follower's cooperative plan, :mod:`rhlf.formation.plan`).

    Arguments as for :func:`sampled_costs`; ``gains`` the follower's chosen (k_x, k_θ, k_y).
    """
    vd_seq, wd_seq = np.asarray(vd_seq, float), np.asarray(wd_seq, float)
    adx, ady, dth = _desired_motion(vd_seq, wd_seq, dt, increments)
    kx, kt, ky = gains.k_x, gains.k_theta, gains.k_y
    ex, ey, eth = float(e0[0]), float(e0[1]), float(e0[2])
    vp, wp = float(v_prev), float(w_prev)
    dv, dw = (limits.a_max * dt, limits.alpha_max * dt) if limits is not None else (0.0, 0.0)
    n = len(vd_seq)
    vs, ws = np.empty(n), np.empty(n)
    for k in range(n):
        ce, se = math.cos(eth), math.sin(eth)
        vd = float(vd_seq[k])
        v = vd * ce + kx * ex
        w = float(wd_seq[k]) + kt * eth + ky * vd * ey * (se / eth if eth != 0.0 else 1.0)
        if limits is not None:              # law.saturate, inline
            v = min(max(min(max(v, vp - dv), vp + dv), -limits.v_max), limits.v_max)
            w = min(max(min(max(w, wp - dw), wp + dw), -limits.w_max), limits.w_max)
        vs[k], ws[k] = vp, wp = v, w
        h = w * (0.5 * dt)
        sh = math.sin(h)
        chord = v * dt * (sh / h if h != 0.0 else 1.0)
        yx = ex + (ce * adx[k] - se * ady[k])
        yy = ey + (ce * ady[k] + se * adx[k])
        rc, rs = math.cos(h), -sh
        tx = rc * yx - rs * yy - chord
        ty = rc * yy + rs * yx
        ex, ey = rc * tx - rs * ty, rc * ty + rs * tx
        eth = eth + (float(dth[k]) - 2.0 * h)
    return vs, ws
