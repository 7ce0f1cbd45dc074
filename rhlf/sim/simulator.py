"""In-process simulator of n unicycles under the formation controllers.

Sampled control at the scenario's δ (0.1 s): at each sample every follower's controller sees the true
poses and, for its leaders, the velocities they applied over the last period (what a robot's SIP
reports), computes its command, and all robots then move along exact arcs for δ with their commands
held. The group leader follows its program, saturated to the same limits as the followers.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Mapping, Protocol

import numpy as np

from rhlf.avoidance.ring import Body, teammates_in_frame
from rhlf.avoidance.safety import SafetyLayer, SafetySettings
from rhlf.control.law import Limits, P3DX_LIMITS, arc_step, saturate, tracking_error
from rhlf.formation.graph import Schedule
from rhlf.formation.narrow import NarrowWatch, RoomReport
from rhlf.formation.desired import RobotState, desired_state
from rhlf.formation.follower import Command, FollowerController
from rhlf.formation.plan import LEADER_PLAN_S, Plan, current_plan, program_plan
from rhlf.control.geometry import BearingFrame, Pose
from rhlf.sim.metrics import FollowerMetrics, follower_metrics, metrics_document
from rhlf.formation.scenario import Scenario
from rhlf.sim.world import SimWorld


class Stepper(Protocol):
    """Anything with the :meth:`FollowerController.step` signature."""

    def step(self, t: float, own: Pose | RobotState, leaders: Mapping[str, RobotState]) -> Command: ...


@dataclass
class FollowerLog:
    """One follower's samples: t (s), e (N,3: m, m, rad), gains (N,3: k_x, k_θ, k_y), commands, timing."""

    name: str
    t: list = field(default_factory=list)
    e: list = field(default_factory=list)
    gains: list = field(default_factory=list)
    v: list = field(default_factory=list)
    w: list = field(default_factory=list)
    v_d: list = field(default_factory=list)
    w_d: list = field(default_factory=list)
    desired: list = field(default_factory=list)
    decision_time_s: list = field(default_factory=list)
    saturated: list = field(default_factory=list)
    plans: list = field(default_factory=list)
    """The follower's cooperative plans, one per sample (runs with plans only)."""

    def add(self, cmd: Command) -> None:
        i = cmd.info
        self.t.append(i.t)
        self.e.append(i.error)
        self.gains.append((i.gains.k_x, i.gains.k_theta, i.gains.k_y))
        self.v.append(cmd.v)
        self.w.append(cmd.w)
        self.v_d.append(i.v_d)
        self.w_d.append(i.w_d)
        self.desired.append(i.desired.as_array())
        self.decision_time_s.append(i.decision_time_s)
        self.saturated.append(i.saturated.any)

    def arrays(self) -> dict[str, np.ndarray]:
        """The log as numpy arrays."""
        return {k: np.asarray(getattr(self, k)) for k in
                ("t", "e", "gains", "v", "w", "v_d", "w_d", "desired", "decision_time_s", "saturated")}


@dataclass
class WorldLog:
    """What the world saw in a run with bodies (:func:`simulate` ``bodies``): contacts ((t s, robot, other or
    "wall")), each robot's least clearance to anything (m), its least gap straight ahead to a wall while moving
    beyond the stop distance of the speed it is sent (m, at each command, from the poses it was decided at;
    negative: closer than the stop distance) and the same to a teammate's body as it stands, the safety
    layer's episodes per robot, and the team's switches to and from the column ((schedule time s, formation))."""

    contacts: list = field(default_factory=list)
    clearance_m: dict = field(default_factory=dict)
    stop_margin_m: dict = field(default_factory=dict)
    teammate_stop_margin_m: dict = field(default_factory=dict)
    episodes: dict = field(default_factory=dict)
    switches: list = field(default_factory=list)
    worst: dict = field(default_factory=dict)
    """Per robot, (t s, v m/s, gap ahead m) where its stop margin was least."""

    def document(self) -> dict:
        """JSON-ready: contacts, switches, per robot the least clearance and stop margin (m) and its episodes."""
        def num(x: float) -> float | None:
            return round(float(x), 4) if np.isfinite(x) else None
        return {"contacts": [[round(t, 2), a, b] for t, a, b in self.contacts],
                "switches": [[round(t, 2), name] for t, name in self.switches],
                "clearance_m": {r: num(v) for r, v in self.clearance_m.items()},
                "stop_margin_m": {r: num(v) for r, v in self.stop_margin_m.items()},
                "teammate_stop_margin_m": {r: num(v) for r, v in self.teammate_stop_margin_m.items()},
                "avoidance": {r: [e.describe() for e in eps] for r, eps in self.episodes.items()}}


@dataclass
class SimResult:
    """Trajectories and follower logs of one run."""

    scenario: Scenario
    gains: str
    bearing: BearingFrame
    t: np.ndarray
    poses: dict[str, np.ndarray]      # name -> (N, 3) x, y, θ
    commands: dict[str, np.ndarray]   # name -> (N, 2) v, w applied after each sample
    logs: dict[str, FollowerLog]
    schedule: Schedule | None = None
    """The schedule in force at the end (the scenario's, with the narrow-passage switches made); None: the
    scenario's."""
    world: WorldLog | None = None

    def true_errors(self, name: str) -> np.ndarray:
        """(N, 3) tracking errors of follower ``name`` from the true poses of it and its leaders.

        Equal to the logged errors without ``pose_noise``; with it, the formation error the controllers
        actually achieved, as opposed to the one they saw.
        """
        sched = self.schedule or self.scenario.schedule
        out = np.empty((len(self.t), 3))
        for k, t in enumerate(self.t):
            states = {r: RobotState(Pose(*p[k]), *self.commands[r][k - 1]) if k else RobotState(Pose(*p[k]))
                      for r, p in self.poses.items()}
            ds = desired_state(sched.relation_at(name, float(t)), states, self.bearing)
            out[k] = tracking_error(Pose(*self.poses[name][k]), ds.pose)
        return out

    def metrics(self, with_k_y: bool | None = None) -> dict[str, FollowerMetrics]:
        """The metrics of docs/control.md per follower."""
        ky = self.gains == "fast" if with_k_y is None else with_k_y
        out = {}
        for name, log in self.logs.items():
            a = log.arrays()
            out[name] = follower_metrics(a["t"], a["e"], a["gains"], self.scenario.phases, with_k_y=ky)
        return out

    def decision_times(self) -> list[float]:
        """Every gain decision time (s) of every follower."""
        return [d for log in self.logs.values() for d in log.decision_time_s]

    def document(self) -> dict:
        """The JSON document of ``rhlf simulate --json`` (with ``world`` for a run with bodies)."""
        doc = metrics_document(self.scenario.name, self.gains, self.bearing.value, self.metrics(),
                               self.decision_times())
        if self.world is not None:
            doc["world"] = self.world.document()
        return doc


ControllerFactory = Callable[[str, Scenario, Limits, BearingFrame], Stepper]


def simulate(scenario: Scenario, gains: str = "fast", bearing: BearingFrame | str | None = None,
             duration: float | None = None, limits: Limits = P3DX_LIMITS,
             controllers: Mapping[str, Stepper] | ControllerFactory | None = None,
             pose_noise: tuple[float, float] | None = None, seed: int = 0, plans: bool = False,
             teleop: bool = False,
             bodies: Mapping[str, Body] | None = None,
             safety: Mapping[str, SafetySettings] | None = None) -> SimResult:
    """Run a scenario.

    :param gains: gain mode for every follower (``constant``, ``paper``, ``fast``); a label when
        ``controllers`` is given.
    :param bearing: SBOS bearing frame (default: the scenario's).
    :param duration: run length (s); default the scenario's.
    :param limits: velocity/acceleration limits of every robot.
    :param controllers: custom steppers per follower, or a factory ``(name, scenario, limits, bearing) -> stepper``.
    :param pose_noise: (σ position m, σ heading rad) of Gaussian noise on every pose the controllers see (as
        from an estimator, and with that covariance, as an estimator reports it); the logged errors are then the
        controllers' view, the true poses are in ``poses``.
    :param seed: seed of the noise generator.
    :param plans: the robots exchange cooperative plans (:mod:`rhlf.formation.plan`): each sample every
        follower's controller is given the plans published at the previous sample (one period old, as over a
        bus), the group leader's included, and publishes its own.
    :param teleop: with ``plans``, the group leader drives its program as if teleoperated: its plan is only its
        current command (its future unknown to the followers).
    :param bodies: every robot's body and sonar ring: the robots then live in the scenario's walls, each
        under its safety layer (:mod:`rhlf.avoidance.safety`, with ``safety``'s settings or the defaults with
        the limits' deceleration) from its own ideal sonar, contacts are counted, and the team switches to
        the scenario's narrow-passage column from the robots' room reports (:mod:`rhlf.formation.narrow`).
    """
    frame = BearingFrame(bearing if bearing is not None else scenario.bearing)
    dt = scenario.dt
    n = int(round((scenario.duration if duration is None else duration) / dt))
    followers = scenario.followers

    def own_controllers(schedule: Schedule) -> dict[str, Stepper]:
        return {f: FollowerController(f, schedule, gains, limits, frame, dt) for f in followers}

    if controllers is None:
        ctl: Mapping[str, Stepper] = own_controllers(scenario.schedule)
    elif callable(controllers):
        ctl = {f: controllers(f, scenario, limits, frame) for f in followers}
    else:
        ctl = controllers
    poses = dict(scenario.robots)
    vel = {r: (0.0, 0.0) for r in poses}
    logs = {f: FollowerLog(f) for f in followers}
    traj = {r: np.empty((n + 1, 3)) for r in poses}
    cmds = {r: np.zeros((n + 1, 2)) for r in poses}
    times = np.arange(n + 1) * dt
    gl = scenario.group_leader
    rng = np.random.default_rng(seed)
    cov = None if pose_noise is None else np.diag([pose_noise[0] ** 2, pose_noise[0] ** 2, pose_noise[1] ** 2])
    published: dict[str, Plan] | None = {} if plans else None
    n_plan = int(round(LEADER_PLAN_S / dt))
    guard = _Guard(scenario, bodies, safety or {}, limits, dt) if bodies is not None else None
    for k in range(n + 1):
        t = k * dt
        if pose_noise is None:
            seen = poses
        else:
            sp, sh = pose_noise
            seen = {r: Pose(p.x + sp * rng.standard_normal(), p.y + sp * rng.standard_normal(),
                            p.theta + sh * rng.standard_normal()) for r, p in poses.items()}
        states = {r: RobotState(seen[r], *vel[r], cov=cov) for r in poses}
        new_vel = {}
        heard = published
        published = None if heard is None else {}
        for f in followers:
            own = seen[f] if cov is None else states[f]
            cmd = ctl[f].step(t, own, states) if heard is None else ctl[f].step(t, own, states, plans=heard)
            logs[f].add(cmd)
            new_vel[f] = (cmd.v, cmd.w)
            plan = ctl[f].plan() if published is not None and hasattr(ctl[f], "plan") else None
            if plan is not None:
                published[f] = plan
                logs[f].plans.append(plan)
        v0, w0 = scenario.leader.command(t)
        v, w, _ = saturate(v0, w0, *vel[gl], dt, limits)
        new_vel[gl] = (v, w)
        if published is not None:
            published[gl] = (current_plan(gl, t, dt, v0, w0) if teleop else
                             program_plan(gl, scenario.leader, t, n_plan, dt, limits, *vel[gl]))
        if guard is not None:
            new = guard.step(t, poses, new_vel, vel, {f: logs[f].desired[-1] for f in followers})
            if new is not None and controllers is None:
                ctl = own_controllers(new)
        for r in poses:
            traj[r][k] = poses[r].as_array()
            cmds[r][k] = new_vel.get(r, (0.0, 0.0))
        if k < n:
            for r in poses:
                vr, wr = new_vel.get(r, (0.0, 0.0))
                poses[r] = arc_step(poses[r], vr, wr, dt)
            vel = {r: new_vel.get(r, (0.0, 0.0)) for r in poses}
            if guard is not None:
                guard.after_move(t + dt, poses)
    if guard is None:
        return SimResult(scenario, gains, frame, times, traj, cmds, logs)
    return SimResult(scenario, gains, frame, times, traj, cmds, logs, guard.schedule, guard.finish())


class _Guard:
    """The world of a run with bodies: sonar, every robot's safety layer, contacts and the narrow switch."""

    def __init__(self, scenario: Scenario, bodies: Mapping[str, Body], safety: Mapping[str, SafetySettings],
                 limits: Limits, dt: float) -> None:
        self.world = SimWorld(tuple(scenario.walls), bodies)
        self.limits, self.dt = limits, dt
        self.layers = {r: SafetyLayer(bodies[r], safety.get(r) or SafetySettings(decel_mps2=limits.a_max))
                       for r in scenario.robots}
        nw = scenario.narrow
        self.watch = NarrowWatch(nw, scenario.schedule, scenario.formations[nw.formation]) if nw else None
        self.schedule = scenario.schedule
        self.log = WorldLog(clearance_m={r: np.inf for r in scenario.robots},
                            stop_margin_m={r: np.inf for r in scenario.robots},
                            teammate_stop_margin_m={r: np.inf for r in scenario.robots})

    def step(self, t: float, poses: Mapping[str, Pose], new_vel: dict, vel: Mapping, desired: Mapping) -> Schedule | None:
        """Each robot's command through its layer (in place in ``new_vel``); a new schedule when the team switches."""
        reports = {}
        for r, pose in poses.items():
            v, w = new_vel.get(r, (0.0, 0.0))
            others = [p for o, p in poses.items() if o != r]
            goal = None
            if r in desired:
                goal = teammates_in_frame(pose, [Pose(*desired[r])])[0]
            a = self.layers[r].apply(t, v, w, self.world.ranges(r, pose, poses), teammates_in_frame(pose, others), goal)
            v, w, _ = saturate(a.v, a.w, *vel[r], self.dt, self.limits)
            new_vel[r] = (v, w)
            reports[r] = RoomReport(a.width_m, a.blocked)
            self._stop_margins(t, r, poses, v)
        if self.watch is None:
            return None
        new = self.watch.update(t, reports)
        if new is not None:
            self.schedule = new
        return new

    def _stop_margins(self, t: float, r: str, poses: Mapping[str, Pose], v: float) -> None:
        """Robot r's gaps straight ahead to a wall and to a teammate's body beyond the stop distance of the speed
        v (m/s) it is sent at t (s), from the poses the command was decided at (docs/control.md section 6)."""
        if abs(v) <= 0.01:
            return
        lg = self.log
        stop = self.layers[r].settings.stop_distance(v)
        m = self.world.gap_along(r, poses, v, robots=False) - stop
        if m < lg.stop_margin_m[r]:
            lg.stop_margin_m[r] = m
            lg.worst[r] = (t, v, m + stop)
        mate = self.world.gap_along(r, poses, v, walls=False) - stop
        lg.teammate_stop_margin_m[r] = min(lg.teammate_stop_margin_m[r], mate)

    def after_move(self, t: float, poses: Mapping[str, Pose]) -> None:
        """Contacts and clearances once every robot has moved to its pose at t (s)."""
        self.world.record_contacts(t, poses)
        for r in poses:
            self.log.clearance_m[r] = min(self.log.clearance_m[r], self.world.clearance(r, poses))

    def finish(self) -> WorldLog:
        for layer in self.layers.values():
            layer.close_episode()
        self.log.contacts = list(self.world.contacts)
        self.log.episodes = {r: list(layer.episodes) for r, layer in self.layers.items()}
        self.log.switches = list(self.watch.switches) if self.watch is not None else []
        return self.log
