"""The minimum-time yardstick: an estimate of the shortest settling any admissible commands achieve (benchmarks only).

For one phase of a scenario, given the group leader's known future (its program, saturated to its limits):
the shortest time T after the phase's start from which every follower's ‖e‖ = ‖(e_x, e_y, e_θ)‖ stays below
the threshold (0.05, θ in rad) until the phase ends, over every command sequence inside the followers' limits
(|v| ≤ v_max, |ω| ≤ ω_max, |Δv| ≤ a_max·δ, |Δω| ≤ α_max·δ per period δ). ‖e‖ does not depend on the robot's
heading frame: ‖e‖² = |p_d − p|² + wrap(θ_d − θ)².

Method (:func:`min_time_phase`): direct multiple-start optimisation. The followers' commands over the whole
phase are parametrised by their accelerations, constant over blocks of five periods (0.5 s) and bounded by the
limits (box bounds), the velocities clipped to their limits; a roll-out of all followers together (a follower's
desired posture depends on its leaders' motion, so R2 and R3 are optimised jointly; the same exact arcs as the
simulator, compiled by numba where installed) gives ‖e‖ at every period. For a target T the cost is the
squared excess of ‖e‖² over (0.8 · threshold)² from T to the phase's end, plus a small multiple of ‖e‖² before
T (it leads the optimiser towards the formation) and a larger one after T (towards the formation itself),
minimised by scipy's L-BFGS-B from several starts (the best sequence so far compressed in time, holding the
current velocities, a feedback run's commands), gradients by one batch of forward differences. T is found by
bisection. The figure is the settling time, by the metric of docs/control.md, of the best sequence found: the
settling of an admissible command sequence, so an upper bound on the true minimum and an estimate of it (the
optimiser may miss better sequences; the blocks of 0.5 s exclude some).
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
from rhlf.formation.team import relation_poses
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
    chord = v * dt * np.sinc(h / math.pi)
    mid = th + h
    return x + chord * np.cos(mid), y + chord * np.sin(mid), th + 2.0 * h


def _desired(active, poses: dict, frame: BearingFrame):
    new = relation_poses(active.new, poses, frame)
    if active.old is None:
        return new
    old = relation_poses(active.old, poses, frame)
    s = active.blend
    dth = np.arctan2(np.sin(new[2] - old[2]), np.cos(new[2] - old[2]))
    return old[0] + s * (new[0] - old[0]), old[1] + s * (new[1] - old[1]), old[2] + s * dth


class PhaseProblem:
    """The followers' joint motion over one phase from a given start, the group leader's future known."""

    def __init__(self, scenario: Scenario, t0: float, t1: float, start: dict[str, RobotState],
                 limits: Limits = P3DX_LIMITS, block: int = 1, bearing: BearingFrame | None = None) -> None:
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
        self._tables = _relation_tables(self) if _rollout_kernel is not None else None

    def rollout(self, u: np.ndarray, n: int) -> np.ndarray:
        """‖e‖² (M, F, n + 1) of M sequences u (M, F, 2, blocks) of scaled accelerations in [-1, 1] over n periods
        (compiled where numba is installed and no relation blends, else :meth:`rollout_numpy`)."""
        if self._tables is None:
            return self.rollout_numpy(u, n)
        kind, lead, par = self._tables
        st = np.array([[self.start[f].pose.x, self.start[f].pose.y, self.start[f].pose.theta, self.start[f].v,
                        self.start[f].w] for f in self.followers])
        lp = np.array([[p.x, p.y, p.theta] for p, _ in self.leader[:n + 1]])
        lim = self.limits
        out = np.empty((u.shape[0], len(self.followers), n + 1))
        _rollout_kernel(np.ascontiguousarray(u, float), st, lp, kind, lead, par, self.block, self.dt,
                        np.array([lim.v_max, lim.w_max, lim.a_max, lim.alpha_max]), n, out)
        return out

    def rollout_numpy(self, u: np.ndarray, n: int) -> np.ndarray:
        """:meth:`rollout` in numpy."""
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

    def settling(self, e2: np.ndarray) -> float | None:
        """Worst follower's settling time (s after t0) of ‖e‖² (F, N) over the phase by the metric of
        docs/control.md (None: some follower never stays below)."""
        times = self.t0 + self.dt * np.arange(e2.shape[1])
        phase = [p for p in self.scenario.phases if abs(p.t0 - self.t0) < 1e-9]
        worst = 0.0
        for row in e2:
            err = np.column_stack((np.sqrt(row), np.zeros_like(row), np.zeros_like(row)))
            m = follower_metrics(times, err, np.zeros((len(times), 3)), phase).phases[0]
            if m.t_e is None:
                return None
            worst = max(worst, m.t_e)
        return worst

    def verify(self, cmds: dict[str, np.ndarray], n_open: int | None = None, gains: str = "fast") -> float | None:
        """Worst follower's settling time (s after t0) of the first ``n_open`` commands (default all) followed by
        the feedback law to the phase's end."""
        dt, gl = self.dt, self.scenario.group_leader
        if n_open is None:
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


def _relation_tables(problem: PhaseProblem):
    """Each period's relation per follower as arrays for the compiled roll-out (None if a relation blends):
    kind (0 SBOS, 1 SSOS), leader indices (0 the group leader, 1 + i follower i), parameters (SBOS: l, ψ, β,
    leader frame; SSOS: l_ij, l_ik, side sign, β)."""
    index = {problem.scenario.group_leader: 0, **{f: 1 + i for i, f in enumerate(problem.followers)}}
    n, nf = len(problem.relations), len(problem.followers)
    kind = np.zeros((n, nf), np.int64)
    lead = np.zeros((n, nf, 2), np.int64)
    par = np.zeros((n, nf, 4))
    for k, rels in enumerate(problem.relations):
        for i, f in enumerate(problem.followers):
            act = rels[f]
            if act.old is not None:
                return None
            rel = act.new
            if isinstance(rel, Sbos):
                lead[k, i] = index[rel.leader]
                par[k, i] = (rel.l, rel.psi, rel.beta, 1.0 if problem.frame is BearingFrame.LEADER else 0.0)
            else:
                kind[k, i] = 1
                lead[k, i] = (index[rel.leaders[0]], index[rel.leaders[1]])
                par[k, i] = (rel.l[0], rel.l[1], rel.side.sign, rel.beta)
    return kind, lead, par


def _rollout_py(u, st, lp, kind, lead, par, block, dt, lim, n, out):
    """The roll-out of :meth:`PhaseProblem.rollout_numpy`, one sequence at a time in scalar code (for numba)."""
    m, nf = u.shape[0], u.shape[1]
    nb = u.shape[3]
    pose = np.empty((nf + 1, 3))
    for j in range(m):
        vel = st[:, 3:5].copy()
        for i in range(nf):
            pose[1 + i, 0], pose[1 + i, 1], pose[1 + i, 2] = st[i, 0], st[i, 1], st[i, 2]
        for k in range(n + 1):
            pose[0, 0], pose[0, 1], pose[0, 2] = lp[k, 0], lp[k, 1], lp[k, 2]
            for i in range(nf):
                p = par[k, i]
                a0 = lead[k, i, 0]
                if kind[k, i] == 0:
                    b = p[1] + (pose[a0, 2] if p[3] > 0.5 else 0.0)
                    xd, yd, td = pose[a0, 0] + p[0] * math.cos(b), pose[a0, 1] + p[0] * math.sin(b), pose[a0, 2] + p[2]
                else:
                    a1 = lead[k, i, 1]
                    dx, dy = pose[a1, 0] - pose[a0, 0], pose[a1, 1] - pose[a0, 1]
                    d = max(math.sqrt(dx * dx + dy * dy), 1e-9)
                    ux, uy = dx / d, dy / d
                    a = (p[0] * p[0] - p[1] * p[1] + d * d) / (2.0 * d)
                    h = math.sqrt(max(p[0] * p[0] - a * a, 0.0))
                    xd, yd = pose[a0, 0] + a * ux - p[2] * h * uy, pose[a0, 1] + a * uy + p[2] * h * ux
                    td = pose[a0, 2] + p[3]
                dth = td - pose[1 + i, 2]
                dth = math.atan2(math.sin(dth), math.cos(dth))
                ex, ey = xd - pose[1 + i, 0], yd - pose[1 + i, 1]
                out[j, i, k] = ex * ex + ey * ey + dth * dth
            if k == n:
                break
            bk = min(k // block, nb - 1)
            for i in range(nf):
                v = min(max(vel[i, 0] + u[j, i, 0, bk] * lim[2] * dt, -lim[0]), lim[0])
                w = min(max(vel[i, 1] + u[j, i, 1, bk] * lim[3] * dt, -lim[1]), lim[1])
                vel[i, 0], vel[i, 1] = v, w
                hh = 0.5 * w * dt
                chord = v * dt * (math.sin(hh) / hh if hh != 0.0 else 1.0)
                pose[1 + i, 0] += chord * math.cos(pose[1 + i, 2] + hh)
                pose[1 + i, 1] += chord * math.sin(pose[1 + i, 2] + hh)
                pose[1 + i, 2] += 2.0 * hh


try:
    import numba as _numba
    _rollout_kernel = _numba.njit(cache=True, error_model="numpy")(_rollout_py)
except ImportError:                     # without the speed extra: the numpy roll-out
    _rollout_kernel = None


def _solve(problem: PhaseProblem, u0: np.ndarray, k_target: int, n: int, radius: float, maxiter: int,
           shaping: float = 0.05, settle: float = 10.0):
    """L-BFGS-B on the excess of ‖e‖² over radius² from period k_target to n, plus ``shaping`` × Σ‖e‖²·δ before
    it (it leads the optimiser towards the formation) and ``settle`` × Σ‖e‖²·δ after it (towards the formation
    itself, so that the robots end the window moving with it); returns (largest ‖e‖² from k_target on, u)."""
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
        j += settle * problem.dt * e2[:, :, k_target:].sum(axis=(1, 2))
        j += 1e-6 * (batch.reshape(dim + 1, -1) ** 2).sum(1)
        return j[0], (j[1:] - j[0]) / hfd

    x, used, last = u0.ravel(), 0, math.inf
    while used < maxiter:                  # restarted after a failed line search (kinks of the clipped velocities)
        res = optimize.minimize(fun, x, jac=True, method="L-BFGS-B", bounds=[(-1.0, 1.0)] * dim,
                                options={"maxiter": maxiter - used})
        x, used = res.x, used + max(res.nit, 1)
        if res.success or res.fun > last * (1.0 - 1e-4):
            break
        last = res.fun
    e2 = problem.rollout(x.reshape((1,) + shape), n)[0, :, k_target:]
    return float(e2.max()), x.reshape(shape)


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
                   starts: int = 3, hold_s: float = 3.0, margin: float = 0.8, seed: int = 1, maxiter: int = 300,
                   step_s: float = 0.3, budget_s: float = 120.0) -> MinTimeResult:
    """Descend the target settling time from ``upper_s`` (s after the phase start, e.g. the `fast` mode's) in
    steps of ``step_s``, each target solved first from the last verified sequence (the first time from ``warm``,
    a feedback run's (N, 2) commands per follower, which the roll-out reproduces exactly with one-period
    blocks), then from holding the velocities and seeded random sequences (up to ``starts`` in all); stop at the
    first target none of them reaches, or when ``budget_s`` of wall time is spent. See the module doc."""
    t_start = time.perf_counter()
    rng = np.random.default_rng(seed)
    dt, nf = problem.dt, len(problem.followers)
    hold = int(round(hold_s / dt))
    best_t, best_u, solves, tried = None, None, 0, []
    target = upper_s - step_s
    while target > 0.0 and time.perf_counter() - t_start < budget_s:
        k_target = int(round(target / dt))
        n = min(k_target + hold, problem.n_all)
        blocks = int(math.ceil(n / problem.block))
        inits = []
        if best_u is not None:
            inits.append(best_u[:, :, np.minimum(np.arange(blocks), best_u.shape[2] - 1)])
        elif warm is not None:
            inits.append(scaled_accelerations(problem, warm, n))
        inits.append(np.zeros((nf, 2, blocks)))
        while len(inits) < starts:
            inits.append(rng.uniform(-1.0, 1.0, (nf, 2, blocks)))
        found = None
        for u0 in inits[:starts]:
            worst, u = _solve(problem, u0, k_target, n, margin * THRESHOLD, maxiter)
            solves += 1
            if worst >= THRESHOLD ** 2:
                continue
            cmds = problem.commands(u, n)
            checks = [problem.verify(cmds, k) for k in (k_target, n)]      # feedback from the target or the end
            t_ver = min((c for c in checks if c is not None), default=None)
            if t_ver is not None and t_ver <= target + 1e-9:
                found = (t_ver, u)
                break
        tried.append((round(target, 3), found is not None))
        if found is None:
            break
        best_t, best_u = found
        target = min(target, best_t) - step_s
    return MinTimeResult(name, best_t, solves, tried, time.perf_counter() - t_start)
