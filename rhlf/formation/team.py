"""Prediction of the leaders' motion over a horizon, for the `fast` mode's receding horizon.

A follower whose leader is itself a follower (R3 under SSOS on R1 and R2) sees its desired posture move
as that leader converges. Holding the leader's current velocity is a poor prediction of that. Here the
team is rolled forward instead: robots with no relation (the group leader), or whose own leaders' states
are unknown, keep their current (v, ω) along exact arcs; every other robot is simulated closing on its
own desired posture with the tracking law at nominal gains, saturated to the limits. The schedule is
evaluated at each future time, so an upcoming formation switch is part of the prediction.

A robot with a usable cooperative plan (:mod:`rhlf.formation.plan`) is predicted along it instead: its planned
command at each future time, saturated to its limits from the previous one (which leaves an admissible plan as
it is and turns a teleoperated leader's current command into the ramp its robot makes towards it).
"""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from rhlf.control import predict_jit
from rhlf.control.law import Gains, Limits, arc_step, control_law, saturate, tracking_error
from rhlf.formation.desired import DesiredState, RobotState, desired_state
from rhlf.formation.graph import ActiveRelation, Relation, Sbos, Schedule
from rhlf.formation.plan import Plan
from rhlf.control.geometry import BearingFrame, wrap_angle

#: Gains assumed for a leader that is itself a follower (the best constant gains of the benchmark's grid).
NOMINAL_LEADER_GAINS = Gains(0.8, 2.5, 32.0)


def _needed(schedule: Schedule, names: Sequence[str], times: Sequence[float], planned=frozenset()) -> list[str]:
    out: set[str] = set()
    todo = list(names)
    while todo:
        r = todo.pop()
        if r in out:
            continue
        out.add(r)
        if r in planned:                  # predicted along its plan: its own leaders are not needed
            continue
        for t in times:
            rel = schedule.formation_at(t).relations.get(r)
            if rel is not None:
                todo.extend(rel.leaders)
    return [r for r in schedule.robots if r in out]


def predict_team(schedule: Schedule, t: float, states: Mapping[str, RobotState], targets: Sequence[str], n: int,
                 dt: float, bearing: BearingFrame, limits: Limits,
                 gains: Gains = NOMINAL_LEADER_GAINS,
                 rates: Mapping[str, tuple[float, float]] | None = None,
                 robot_limits: Mapping[str, Limits] | None = None,
                 plans: Mapping[str, Plan] | None = None) -> dict[str, list[RobotState]]:
    """States (pose and the command held over the next period) of ``targets`` at t + k·dt, k = 0..n.

    :param states: current states (pose, last applied v m/s and ω rad/s) of every robot known.
    :param targets: robots whose trajectories are wanted (their leaders are predicted as needed).
    :param rates: measured (dv/dt m/s², dω/dt rad/s²) of robots that are not simulated (e.g. the group
        leader), extrapolated within the limits; default: velocities held.
    :param robot_limits: each robot's own limits, by name; a robot not in it is predicted with ``limits``.
    :param plans: usable cooperative plans by robot (on the clock of t); those robots follow their plans.
    """
    rates = rates or {}
    own = robot_limits or {}
    plans = plans or {}
    times = [t, t + n * dt]
    robots = [r for r in _needed(schedule, targets, times, frozenset(plans)) if r in states]
    simulated = {}
    for r in robots:
        rels = [schedule.formation_at(tt).relations.get(r) for tt in times]
        simulated[r] = r not in plans and all(rel is not None and all(l in robots for l in rel.leaders)
                                              for rel in rels)
    pose = {r: states[r].pose for r in robots}
    cmd = {r: (states[r].v, states[r].w) for r in robots}
    lim = {r: own.get(r, limits) for r in robots}
    out: dict[str, list[RobotState]] = {r: [] for r in robots}
    for k in range(n + 1):
        tk = t + k * dt
        now: dict[str, RobotState] = {}
        for r in robots:
            plan = plans.get(r)
            if plan is not None:
                cmd[r] = saturate(*plan.command(tk), *cmd[r], dt, lim[r])[:2]
            elif simulated[r]:
                ds = desired_state(schedule.relation_at(r, tk), now, bearing)
                v, w = control_law(tracking_error(pose[r], ds.pose), ds.v_d, ds.w_d, gains)
                cmd[r] = saturate(v, w, *cmd[r], dt, lim[r])[:2]
            elif k > 0 and r in rates:
                dv, dw = rates[r]
                cmd[r] = saturate(cmd[r][0] + dv * dt, cmd[r][1] + dw * dt, *cmd[r], dt, lim[r])[:2]
            now[r] = RobotState(pose[r], *cmd[r])
            out[r].append(now[r])
        for r in robots:
            pose[r] = arc_step(pose[r], cmd[r][0], cmd[r][1], dt)
    return out


def horizon_relations(schedule: Schedule, follower: str, t: float, n: int, dt: float,
                      active: ActiveRelation | None = None, hold: bool = True) -> list[ActiveRelation]:
    """The relation the follower's prediction tracks at t + k·dt (s), k = 0..n.

    The schedule's while it is the relation in force at t (``active``, the near-singular SSOS fallback of
    :mod:`rhlf.formation.degenerate`, in its place when given). With ``hold``, a change of relation inside the
    horizon is not predicted: the relation of the last period before it is kept to the end. A gain decision
    wants that: at a change its gains are chosen afresh (free of the Lyapunov rule), so gains held across the
    change would be judged on errors they will never act on (and a posture that jumps, at a formation switch,
    makes that judgement pick the gains of the next problem now, where on noisy estimates they shake the robot
    out of its place). Without ``hold`` (a follower's published plan) the schedule is predicted as it is.
    """
    now = schedule.relation_at(follower, t)
    out: list[ActiveRelation] = []
    for k in range(n + 1):
        rel = schedule.relation_at(follower, t + k * dt) if k else now
        if rel.since == now.since:
            if active is not None and rel.old is None:
                rel = active
        elif hold:
            rel = out[-1]
        out.append(rel)
    return out


def desired_path(schedule: Schedule, follower: str, t: float, predicted: Mapping[str, list[RobotState]], n: int,
                 dt: float, bearing: BearingFrame, active: ActiveRelation | None = None,
                 hold: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Predicted v_d, ω_d per period (n,) and the desired posture's increments (n, 3) in its own frame.

    ``predicted`` holds the leaders' predicted states for k = 0..n (from :func:`predict_team`); the relation at
    each step is :func:`horizon_relations`' (``active`` and ``hold`` as there).
    """
    ds: list[DesiredState] = []
    for k, rel in enumerate(horizon_relations(schedule, follower, t, n, dt, active, hold)):
        leaders = {r: s[k] for r, s in predicted.items()}
        ds.append(desired_state(rel, leaders, bearing))
    vd = np.array([d.v_d for d in ds[:n]])
    wd = np.array([d.w_d for d in ds[:n]])
    inc = np.empty((n, 3))
    for k in range(n):
        a, b = ds[k].pose, ds[k + 1].pose
        c, s = math.cos(a.theta), math.sin(a.theta)
        dx, dy = b.x - a.x, b.y - a.y
        inc[k] = (c * dx + s * dy, -s * dx + c * dy, wrap_angle(b.theta - a.theta))
    return vd, wd, inc


def relation_poses(rel: Relation, poses: Mapping[str, tuple], frame: BearingFrame, strict: bool = False) -> tuple | None:
    """Desired (x, y, θ) arrays of one relation from arrays of the leaders' (x, y, θ) (m, rad): eq. 2 for SBOS,
    the circles' intersection on the relation's side for SSOS (where they do not meet, the point on the line
    through the leaders at the distance from leader j the geometry gives; ``strict``: None instead)."""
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
    h2 = l1 * l1 - a * a
    if strict and np.any(h2 <= 0.0):
        return None
    h = np.sqrt(np.maximum(h2, 0.0))
    s = rel.side.sign
    return xj + a * ux - s * h * uy, yj + a * uy + s * h * ux, thj + rel.beta


def _plan_track(st: RobotState, plan: Plan, t: float, n: int, dt: float, lim: Limits) -> tuple:
    """(x, y, θ) arrays (n + 1,) of a robot along its plan from its state at t (s): the planned command of each
    period (an admissible plan as it is; a current command only, the ramp towards it within the limits)."""
    v, w = _plan_commands(st, plan, t, n, dt, lim)
    h = (0.5 * dt) * w
    th = np.empty(n + 1)
    th[0] = 0.0
    np.cumsum(h + h, out=th[1:])
    th += st.pose.theta
    step = (dt * v) * np.sinc(h / math.pi) * np.exp(1j * (th[:-1] + h))     # chords along the arcs
    z = np.empty(n + 1, complex)
    z[0] = 0.0
    np.cumsum(step, out=z[1:])
    z += complex(st.pose.x, st.pose.y)
    return z.real, z.imag, th


def planned_path(schedule: Schedule, follower: str, t: float, states: Mapping[str, RobotState],
                 plans: Mapping[str, Plan], n: int, dt: float, bearing: BearingFrame, limits: Limits,
                 active: ActiveRelation | None = None,
                 robot_limits: Mapping[str, Limits] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """:func:`desired_path` (with ``hold``) in a few array operations, when it applies (else None): no blend in
    force at t (the relation then holds over the whole horizon; ``active``, the SSOS fallback, if given), every
    leader of it with a usable plan, and for SSOS circles that meet all along. v_d and ω_d per period are those
    of the arcs the increments describe."""
    rel = active if active is not None else schedule.relation_at(follower, t)
    if rel.old is not None:
        return None
    if not all(r in plans and r in states for r in rel.new.leaders):
        return None
    own = robot_limits or {}
    if predict_jit.AVAILABLE:
        return _planned_path_compiled(rel.new, states, plans, t, n, dt, bearing, own, limits)
    tracks = {r: _plan_track(states[r], plans[r], t, n, dt, own.get(r, limits)) for r in rel.new.leaders}
    xyth = relation_poses(rel.new, tracks, bearing, strict=True)
    if xyth is None:
        return None
    x, y, th = xyth
    c, s = np.cos(th[:-1]), np.sin(th[:-1])
    dx, dy = np.diff(x), np.diff(y)
    dth = np.diff(th)
    dth = np.arctan2(np.sin(dth), np.cos(dth))
    inc = np.column_stack((c * dx + s * dy, -s * dx + c * dy, dth))
    h = 0.5 * dth
    sinc = np.where(h != 0.0, np.sin(h) / np.where(h != 0.0, h, 1.0), 1.0)
    vd = (inc[:, 0] * np.cos(h) + inc[:, 1] * np.sin(h)) / (dt * sinc)
    return vd, dth / dt, inc


def _plan_commands(st: RobotState, plan: Plan, t: float, n: int, dt: float, lim: Limits) -> tuple:
    """The (v, ω) arrays (n,) a robot is predicted to apply along its plan: the planned commands (an admissible
    plan as it is), or for a current command only the ramp towards it within the limits."""
    if plan.known:
        return plan.commands(t, n, dt)
    ramp = np.arange(1, n + 1) * dt
    v = st.v + np.clip(plan.v[0] - st.v, -lim.a_max * ramp, lim.a_max * ramp)
    w = st.w + np.clip(plan.w[0] - st.w, -lim.alpha_max * ramp, lim.alpha_max * ramp)
    return np.clip(v, -lim.v_max, lim.v_max), np.clip(w, -lim.w_max, lim.w_max)


def _planned_path_compiled(rel: Relation, states, plans, t, n, dt, bearing, own, limits):
    """:func:`planned_path` by the compiled kernel of :mod:`rhlf.control.predict_jit` (the same formulas, in order)."""
    names = rel.leaders
    cmds = [_plan_commands(states[r], plans[r], t, n, dt, own.get(r, limits)) for r in names]
    v = np.array([c[0] for c in cmds])
    w = np.array([c[1] for c in cmds])
    x0 = np.array([states[r].pose.x for r in names])
    y0 = np.array([states[r].pose.y for r in names])
    th0 = np.array([states[r].pose.theta for r in names])
    if isinstance(rel, Sbos):
        kind, p = 0, np.array([rel.l, rel.psi, rel.beta, 1.0 if bearing is BearingFrame.LEADER else 0.0])
    else:
        kind, p = 1, np.array([rel.l[0], rel.l[1], rel.side.sign, rel.beta])
    vd, wd, inc = np.empty(n), np.empty(n), np.empty((n, 3))
    if not predict_jit.path_kernel()(x0, y0, th0, v, w, float(dt), kind, p, vd, wd, inc):
        return None
    return vd, wd, inc
