"""The minimum-time yardstick: an estimate of the shortest settling any admissible commands achieve (benchmarks only).

For one phase of a scenario, given the group leader's known future (its program, saturated to its limits):
the shortest time T after the phase's start from which every follower's ‖e‖ = ‖(e_x, e_y, e_θ)‖ stays below
the threshold (0.05, θ in rad) until the phase ends, over every command sequence inside the followers' limits
(|v| ≤ v_max, |ω| ≤ ω_max, |Δv| ≤ a_max·δ, |Δω| ≤ α_max·δ per period δ). ‖e‖ does not depend on the robot's
heading frame: ‖e‖² = |p_d − p|² + wrap(θ_d − θ)².

Method (:func:`min_time_phase`): direct multiple-start optimisation. The followers' commands are parametrised
by their accelerations, constant over blocks of a few periods and bounded by the limits (box bounds), the
velocities clipped to their limits; a rollout of all followers together (a follower's desired posture depends
on its leaders' motion, so R2 and R3 are optimised jointly) gives ‖e‖ at every period. For a target T the cost
is the squared excess of ‖e‖² over (0.9 · threshold)² from T to T + ``hold_s`` (and a small multiple of ‖e‖²
before T, which leads the optimiser towards the formation), minimised by scipy's L-BFGS-B
from several starts (holding the current velocities, the previous feasible solution compressed in time, and
seeded random sequences), gradients by one vectorised batch of forward differences. T is found by bisection
over the feasible targets. A candidate only counts when it is verified: after its commands end, the followers
continue under the feedback law (`fast`, the same controller as the runtime) until the phase ends, and the
settling time of the whole trajectory by the metric of docs/control.md is the figure. So the result is an
admissible command sequence's settling time: an upper bound on the true minimum, an estimate of it.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize

from rhlf.control.geometry import BearingFrame, Pose, wrap_angle
from rhlf.control.law import Limits, P3DX_LIMITS, arc_step, saturate
from rhlf.formation.desired import RobotState
from rhlf.formation.follower import FollowerController
from rhlf.formation.graph import Sbos
from rhlf.formation.scenario import Scenario
from rhlf.sim.metrics import follower_metrics

THRESHOLD = 0.05


@dataclass(frozen=True)
class MinTimeResult:
    """The estimate of one phase: settling time (s after the phase start; None: no verified sequence), the
    optimiser's starts and solves, the targets tried (s, feasible or not) and the wall time (s)."""

    phase: str
    t_settle: float | None
    solves: int
    tried: list = field(default_factory=list)
    wall_s: float = 0.0


def _arc(x, y, th, v, w, dt):
    """Exact arcs of (v, ω) held for dt, on arrays."""
    h = 0.5 * w * dt
    with np.errstate(invalid="ignore", divide="ignore"):
        chord = v * dt * np.where(h != 0.0, np.sin(h) / np.where(h != 0.0, h, 1.0), 1.0)
    mid = th + h
    return x + chord * np.cos(mid), y + chord * np.sin(mid), th + 2.0 * h


def _relation_pose(rel, poses: dict, frame: BearingFrame):
    """Desired (x, y, θ) arrays of one relation from the leaders' pose arrays."""
    if isinstance(rel, Sbos):
        x, y, th = poses[rel.leader]
        bearing = rel.psi + (th if frame is BearingFrame.LEADER else 0.0)
        return x + rel.l * np.cos(bearing), y + rel.l * np.sin(bearing), th + rel.beta
    (xj, yj, thj), (xk, yk, _) = poses[rel.leaders[0]], poses[rel.leaders[1]]
    l1, l2 = rel.l
    dx, dy = xk - xj, yk - yj
    d = np.maximum(np.hypot(dx, dy), 1e-9)
    ux, uy = dx / d, dy / d
    a = (l1 * l1 - l2 * l2 + d * d) / (2.0 * d)
    h = np.sqrt(np.maximum(l1 * l1 - a * a, 0.0))
    s = rel.side.sign
    return xj + a * ux - s * h * uy, yj + a * uy + s * h * ux, thj + rel.beta


def _desired(active, poses: dict, frame: BearingFrame):
    new = _relation_pose(active.new, poses, frame)
    if active.old is None:
        return new
    old = _relation_pose(active.old, poses, frame)
    s = active.blend
    dth = np.arctan2(np.sin(new[2] - old[2]), np.cos(new[2] - old[2]))
    return old[0] + s * (new[0] - old[0]), old[1] + s * (new[1] - old[1]), old[2] + s * dth


class PhaseProblem:
    """The followers' joint motion over one phase from a given start, the group leader's future known."""

    def __init__(self, scenario: Scenario, t0: float, t1: float, start: dict[str, RobotState],
                 limits: Limits = P3DX_LIMITS, block: int = 3, bearing: BearingFrame | None = None) -> None:
        self.scenario, self.t0, self.t1, self.limits, self.block = scenario, t0, t1, limits, block
        self.dt = scenario.dt
        self.frame = BearingFrame(bearing if bearing is not None else scenario.bearing)
        self.followers = list(scenario.followers)
        self.start = dict(start)
        self.n_all = int(round((t1 - t0) / self.dt))
        gl = scenario.group_leader
        pose, vw = start[gl].pose, (start[gl].v, start[gl].w)
        self.leader = []                     # (pose, command applied over the period) per period
        for k in range(self.n_all + 1):
            v, w, _ = saturate(*scenario.leader.command(t0 + k * self.dt), *vw, self.dt, limits)
            self.leader.append((pose, (v, w)))
            pose, vw = arc_step(pose, v, w, self.dt), (v, w)
        self.relations = [{f: scenario.schedule.relation_at(f, t0 + k * self.dt) for f in self.followers}
                          for k in range(self.n_all + 1)]

    def rollout(self, u: np.ndarray, n: int) -> np.ndarray:
        """‖e‖² (M, F, n + 1) of M sequences u (M, F, 2, blocks) of scaled accelerations in [-1, 1] over n periods."""
        m, nf = u.shape[0], len(self.followers)
        lim, dt = self.limits, self.dt
        x = np.empty((m, nf)); y = np.empty((m, nf)); th = np.empty((m, nf))
        v = np.empty((m, nf)); w = np.empty((m, nf))
        for i, f in enumerate(self.followers):
            s = self.start[f]
            x[:, i], y[:, i], th[:, i], v[:, i], w[:, i] = s.pose.x, s.pose.y, s.pose.theta, s.v, s.w
        gl = self.scenario.group_leader
        out = np.empty((m, nf, n + 1))
        for k in range(n + 1):
            lp = self.leader[k][0]
            poses = {gl: (np.full(m, lp.x), np.full(m, lp.y), np.full(m, lp.theta))}
            for i, f in enumerate(self.followers):
                poses[f] = (x[:, i], y[:, i], th[:, i])
            for i, f in enumerate(self.followers):
                xd, yd, thd = _desired(self.relations[k][f], poses, self.frame)
                dth = np.arctan2(np.sin(thd - th[:, i]), np.cos(thd - th[:, i]))
                out[:, i, k] = (xd - x[:, i]) ** 2 + (yd - y[:, i]) ** 2 + dth * dth
            if k == n:
                break
            b = min(k // self.block, u.shape[3] - 1)
            v = np.clip(v + u[:, :, 0, b] * (lim.a_max * dt), -lim.v_max, lim.v_max)
            w = np.clip(w + u[:, :, 1, b] * (lim.alpha_max * dt), -lim.w_max, lim.w_max)
            x, y, th = _arc(x, y, th, v, w, dt)
        return out

    def commands(self, u: np.ndarray, n: int) -> dict[str, np.ndarray]:
        """The (n, 2) commands of each follower for one sequence u (F, 2, blocks)."""
        lim, dt = self.limits, self.dt
        out = {}
        for i, f in enumerate(self.followers):
            v, w = self.start[f].v, self.start[f].w
            rows = []
            for k in range(n):
                b = min(k // self.block, u.shape[2] - 1)
                v = min(max(v + u[i, 0, b] * lim.a_max * dt, -lim.v_max), lim.v_max)
                w = min(max(w + u[i, 1, b] * lim.alpha_max * dt, -lim.w_max), lim.w_max)
                rows.append((v, w))
            out[f] = np.array(rows)
        return out

    def verify(self, cmds: dict[str, np.ndarray], gains: str = "fast") -> float | None:
        """Worst follower's settling time (s after t0) of the commands followed by feedback to the phase's end."""
        dt, gl = self.dt, self.scenario.group_leader
        n_open = len(next(iter(cmds.values())))
        ctl = {f: FollowerController(f, self.scenario.schedule, gains, self.limits, self.frame, dt)
               for f in self.followers}
        state = dict(self.start)
        errs = {f: [] for f in self.followers}
        for k in range(self.n_all + 1):
            t = self.t0 + k * dt
            lp = self.leader[k][0]
            vw = (self.start[gl].v, self.start[gl].w) if k == 0 else self.leader[k - 1][1]
            state[gl] = RobotState(lp, *vw)
            new = {}
            for f in self.followers:
                poses = {r: (np.array([s.pose.x]), np.array([s.pose.y]), np.array([s.pose.theta]))
                         for r, s in state.items()}
                xd, yd, thd = _desired(self.relations[k][f], poses, self.frame)
                p = state[f].pose
                errs[f].append((float(xd[0]) - p.x, float(yd[0]) - p.y, wrap_angle(float(thd[0]) - p.theta)))
                if k < n_open:
                    new[f] = tuple(cmds[f][k])
                else:
                    if k == n_open:
                        ctl[f].reset(state[f].v, state[f].w)
                    c = ctl[f].step(t, p, state)
                    new[f] = (c.v, c.w)
            if k == self.n_all:
                break
            for f in self.followers:
                state[f] = RobotState(arc_step(state[f].pose, *new[f], dt), *new[f])
        times = self.dt * np.arange(self.n_all + 1) + self.t0
        worst = 0.0
        phase = [p for p in self.scenario.phases if abs(p.t0 - self.t0) < 1e-9]
        for f in self.followers:
            m = follower_metrics(times, np.array(errs[f]), np.zeros((len(times), 3)), phase).phases[0]
            if m.t_e is None:
                return None
            worst = max(worst, m.t_e)
        return worst


def _solve(problem: PhaseProblem, u0: np.ndarray, k_target: int, n: int, radius: float, maxiter: int,
           shaping: float = 0.05):
    """L-BFGS-B on the excess of ‖e‖² over radius² from period k_target to n, plus ``shaping`` × Σ‖e‖²·δ before
    it (it leads the optimiser towards the formation); returns (largest ‖e‖² from k_target on, u)."""
    shape = u0.shape
    dim = u0.size
    eye = np.eye(dim)
    hfd = 1e-6
    r2 = radius * radius

    def fun(z):
        batch = np.vstack([z, z + hfd * eye]).reshape((dim + 1,) + shape)
        e2 = problem.rollout(batch, n)
        j = (np.maximum(e2[:, :, k_target:] - r2, 0.0) ** 2).sum(axis=(1, 2)) * 1e4
        j += shaping * problem.dt * e2[:, :, :k_target].sum(axis=(1, 2))
        j += 1e-6 * (batch.reshape(dim + 1, -1) ** 2).sum(1)
        return j[0], (j[1:] - j[0]) / hfd

    res = optimize.minimize(fun, u0.ravel(), jac=True, method="L-BFGS-B", bounds=[(-1.0, 1.0)] * dim,
                            options={"maxiter": maxiter})
    e2 = problem.rollout(res.x.reshape((1,) + shape), n)[0, :, k_target:]
    return float(e2.max()), res.x.reshape(shape)


def scaled_accelerations(problem: PhaseProblem, commands: dict[str, np.ndarray], n: int) -> np.ndarray:
    """A sequence u (F, 2, blocks) close to given (N, 2) commands per follower (their mean acceleration over each
    block, scaled to the limits): the warm start from a feedback run."""
    lim, dt, b = problem.limits, problem.dt, problem.block
    blocks = int(math.ceil(n / b))
    u = np.zeros((len(problem.followers), 2, blocks))
    for i, f in enumerate(problem.followers):
        c = np.vstack([[problem.start[f].v, problem.start[f].w], commands[f][:n]])
        acc = np.diff(c, axis=0) / dt
        for j in range(blocks):
            seg = acc[j * b:(j + 1) * b]
            if len(seg):
                u[i, 0, j] = seg[:, 0].mean() / lim.a_max
                u[i, 1, j] = seg[:, 1].mean() / lim.alpha_max
    return np.clip(u, -1.0, 1.0)


def min_time_phase(problem: PhaseProblem, name: str, upper_s: float, warm: dict[str, np.ndarray] | None = None,
                   starts: int = 4, hold_s: float = 2.0, margin: float = 0.9, seed: int = 1, maxiter: int = 100,
                   resolution_s: float = 0.2, budget_s: float = 60.0) -> MinTimeResult:
    """Bisection over the target settling time in (0, ``upper_s``] (s after the phase start, e.g. the `fast`
    mode's), each target tried from up to ``starts`` starts (``warm``: commands of a feedback run over the
    phase, (N, 2) per follower, the first start); see the module doc. Stops at ``resolution_s`` or when
    ``budget_s`` of wall time is spent."""
    t_start = time.perf_counter()
    rng = np.random.default_rng(seed)
    dt, nf = problem.dt, len(problem.followers)
    hold = int(round(hold_s / dt))
    lo, hi = 0.0, upper_s
    best_t, best_u, solves, tried = None, None, 0, []
    while hi - lo > resolution_s and time.perf_counter() - t_start < budget_s:
        target = hi if best_t is None else 0.5 * (lo + hi)
        k_target = int(round(target / dt))
        n = min(k_target + hold, problem.n_all)
        blocks = int(math.ceil(n / problem.block))
        inits = []
        if best_u is not None:                     # the last feasible sequence compressed in time
            idx = (np.arange(blocks) * best_t / max(target, 1e-9)).astype(int)
            inits.append(best_u[:, :, np.minimum(idx, best_u.shape[2] - 1)])
        if warm is not None:
            inits.append(scaled_accelerations(problem, warm, n))
        inits.append(np.zeros((nf, 2, blocks)))
        while len(inits) < starts:
            inits.append(rng.uniform(-1.0, 1.0, (nf, 2, blocks)))
        found = None
        for u0 in inits:
            worst, u = _solve(problem, u0, k_target, n, margin * THRESHOLD, maxiter)
            solves += 1
            if worst < THRESHOLD ** 2:
                t_ver = problem.verify(problem.commands(u, n))
                if t_ver is not None:
                    found = (t_ver, u)
                    break
        tried.append((target, found is not None))
        if found is not None:
            if best_t is None or found[0] < best_t:
                best_t, best_u = found
            hi = min(target, found[0])
        else:
            if best_t is None:                     # not even the upper bound: give up
                break
            lo = target
    return MinTimeResult(name, best_t, solves, tried, time.perf_counter() - t_start)
