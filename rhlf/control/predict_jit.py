"""The sampled, saturated closed-loop prediction of :class:`rhlf.control.predict.SampledPredictor`, compiled by numba.

Optional: with numba installed (the ``speed`` extra) the `fast` gain decision runs this kernel, one candidate at
a time in compiled scalar code, instead of the numpy form, whose time is dominated by the overhead of some 550
small numpy calls per decision. Both compute the same prediction (same formulas, same order within a candidate;
the numpy form's complex-number position update is reassociated here into the equivalent real operations), so
costs agree to rounding (the tests require 1e-11 relative). Without numba, :data:`AVAILABLE` is False and
nothing here is compiled.

Units as in :mod:`rhlf.control.predict`: errors in m and rad, velocities in m/s and rad/s, dt in s.
"""
from __future__ import annotations

import importlib.util
import math
from typing import Callable

import numpy as np

#: Whether numba is installed (it is imported, and the kernel compiled or loaded from numba's cache, only when
#: first asked for by :func:`kernel`, so that programs that never predict do not pay for it).
AVAILABLE = importlib.util.find_spec("numba") is not None


def _sampled_costs(kx, ky, kt, e0, vp0, wp0, vd, wd, adx, ady, dth, dt, lim, wrun, wend, terminal, out, end):
    """Cost of every candidate into ``out``; its final error (e_x, e_y, e_θ) into ``end`` (candidates × 3).

    kx, ky, kt: candidate gains (c,). e0: (e_x, e_y, e_θ) now. vp0, wp0: the command of the last period.
    vd, wd, adx, ady, dth: per period (n,), the desired velocities and the desired posture's motion in its own
    frame. lim: (v_max, ω_max, a_max·dt, α_max·dt), or empty for no saturation. wrun: running weights per
    period (already × dt), wend: terminal weights; terminal: whether the terminal cost is added.
    """
    n, c = vd.shape[0], kx.shape[0]
    sat = lim.shape[0] == 4
    for j in range(c):
        ex, ey, eth = e0[0], e0[1], e0[2]
        vp, wp = vp0, wp0
        cost = 0.0
        for k in range(n):
            cost += wrun[0] * ex * ex + wrun[1] * ey * ey + wrun[2] * eth * eth
            ce, se = math.cos(eth), math.sin(eth)
            v = vd[k] * ce + kx[j] * ex
            w = wd[k] + kt[j] * eth + ky[j] * vd[k] * ey * (se / eth if eth != 0.0 else 1.0)
            if sat:                     # the acceleration window around the last command, then the limits
                v = min(max(min(max(v, vp - lim[2]), vp + lim[2]), -lim[0]), lim[0])
                w = min(max(min(max(w, wp - lim[3]), wp + lim[3]), -lim[1]), lim[1])
            vp, wp = v, w
            h = w * (0.5 * dt)
            sh = math.sin(h)
            chord = v * dt * (sh / h if h != 0.0 else 1.0)
            # z' = r·(r·(z + u·a_d) − chord) with z = e_x + i e_y, u = e^{i e_θ}, r = e^{−ih}
            yx = ex + (ce * adx[k] - se * ady[k])
            yy = ey + (ce * ady[k] + se * adx[k])
            rc, rs = math.cos(h), -sh
            tx = rc * yx - rs * yy - chord
            ty = rc * yy + rs * yx
            ex, ey = rc * tx - rs * ty, rc * ty + rs * tx
            eth = eth + (dth[k] - 2.0 * h)
        if terminal:
            cost += wend[0] * ex * ex + wend[1] * ey * ey + wend[2] * eth * eth
        out[j] = cost
        end[j, 0], end[j, 1], end[j, 2] = ex, ey, eth


_SIGNATURE = ("void(f8[::1], f8[::1], f8[::1], f8[::1], f8, f8, f8[::1], f8[::1], f8[::1], f8[::1], f8[::1], f8, "
              "f8[::1], f8[::1], f8[::1], b1, f8[::1], f8[:, ::1])")
_compiled: Callable | None = None


def kernel() -> Callable:
    """The compiled :func:`_sampled_costs` (raises ImportError without numba)."""
    global _compiled
    if _compiled is None:
        import numba
        _compiled = numba.njit(_SIGNATURE, cache=True, error_model="numpy")(_sampled_costs)
    return _compiled


def kernel_inputs(limits, dt: float) -> np.ndarray:
    """The kernel's ``lim`` argument for :class:`rhlf.control.law.Limits` (or None: no saturation)."""
    if limits is None:
        return np.empty(0)
    return np.array([limits.v_max, limits.w_max, limits.a_max * dt, limits.alpha_max * dt], float)


def _planned_path(x0, y0, th0, v, w, dt, kind, p, vd, wd, inc):
    """The desired path of :func:`rhlf.formation.team.planned_path` into vd, wd (n,) and inc (n, 3); False where
    SSOS circles do not meet (the caller then takes the team roll-out).

    x0, y0, th0: (L,) leaders' poses now; v, w: (L, n) their commands per period; kind 0: SBOS with
    p = (l, ψ, β, leader frame 1/0); kind 1: SSOS with p = (l_ij, l_ik, side sign, β)."""
    n = v.shape[1]
    nl = x0.shape[0]
    xs = x0.copy()
    ys = y0.copy()
    ts = th0.copy()
    px = py = pt = 0.0
    for k in range(n + 1):
        if kind == 0:
            b = p[1] + (ts[0] if p[3] > 0.5 else 0.0)
            qx, qy, qt = xs[0] + p[0] * math.cos(b), ys[0] + p[0] * math.sin(b), ts[0] + p[2]
        else:
            dx, dy = xs[1] - xs[0], ys[1] - ys[0]
            d = max(math.sqrt(dx * dx + dy * dy), 1e-9)
            ux, uy = dx / d, dy / d
            a = (p[0] * p[0] - p[1] * p[1] + d * d) / (2.0 * d)
            h2 = p[0] * p[0] - a * a
            if h2 <= 0.0:
                return False
            h = math.sqrt(h2)
            qx, qy, qt = xs[0] + a * ux - p[2] * h * uy, ys[0] + a * uy + p[2] * h * ux, ts[0] + p[3]
        if k > 0:
            c, s = math.cos(pt), math.sin(pt)
            ddx, ddy = qx - px, qy - py
            dth = math.atan2(math.sin(qt - pt), math.cos(qt - pt))
            ix, iy = c * ddx + s * ddy, -s * ddx + c * ddy
            inc[k - 1, 0], inc[k - 1, 1], inc[k - 1, 2] = ix, iy, dth
            hh = 0.5 * dth
            sinc = math.sin(hh) / hh if hh != 0.0 else 1.0
            vd[k - 1] = (ix * math.cos(hh) + iy * math.sin(hh)) / (dt * sinc)
            wd[k - 1] = dth / dt
        px, py, pt = qx, qy, qt
        if k == n:
            break
        for j in range(nl):
            hh = 0.5 * w[j, k] * dt
            chord = v[j, k] * dt * (math.sin(hh) / hh if hh != 0.0 else 1.0)
            xs[j] += chord * math.cos(ts[j] + hh)
            ys[j] += chord * math.sin(ts[j] + hh)
            ts[j] += 2.0 * hh
    return True


_PATH_SIGNATURE = ("b1(f8[::1], f8[::1], f8[::1], f8[:, ::1], f8[:, ::1], f8, i8, f8[::1], f8[::1], f8[::1], "
                   "f8[:, ::1])")
_compiled_path: Callable | None = None


def path_kernel() -> Callable:
    """The compiled :func:`_planned_path` (raises ImportError without numba)."""
    global _compiled_path
    if _compiled_path is None:
        import numba
        _compiled_path = numba.njit(_PATH_SIGNATURE, cache=True, error_model="numpy")(_planned_path)
    return _compiled_path
