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

from rhlf.control.law import Limits, P3DX_LIMITS, arc_step, saturate, tracking_error
from rhlf.formation.desired import RobotState, desired_state
from rhlf.formation.follower import Command, FollowerController
from rhlf.formation.plan import LEADER_PLAN_S, Plan, current_plan, program_plan
from rhlf.control.geometry import BearingFrame, Pose
from rhlf.sim.metrics import FollowerMetrics, follower_metrics, metrics_document
from rhlf.formation.scenario import Scenario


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
class SimResult:
    """Trajectories and follower logs of one run."""

    scenario: Scenario
    gains: str
    bearing: BearingFrame
    t: np.ndarray
    poses: dict[str, np.ndarray]      # name -> (N, 3) x, y, θ
    commands: dict[str, np.ndarray]   # name -> (N, 2) v, w applied after each sample
    logs: dict[str, FollowerLog]

    def true_errors(self, name: str) -> np.ndarray:
        """(N, 3) tracking errors of follower ``name`` from the true poses of it and its leaders.

        Equal to the logged errors without ``pose_noise``; with it, the formation error the controllers
        actually achieved, as opposed to the one they saw.
        """
        sched = self.scenario.schedule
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
        """The JSON document of ``rhlf simulate --json``."""
        return metrics_document(self.scenario.name, self.gains, self.bearing.value, self.metrics(),
                                self.decision_times())


ControllerFactory = Callable[[str, Scenario, Limits, BearingFrame], Stepper]


def simulate(scenario: Scenario, gains: str = "fast", bearing: BearingFrame | str | None = None,
             duration: float | None = None, limits: Limits = P3DX_LIMITS,
             controllers: Mapping[str, Stepper] | ControllerFactory | None = None,
             pose_noise: tuple[float, float] | None = None, seed: int = 0, plans: bool = False,
             teleop: bool = False) -> SimResult:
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
    """
    frame = BearingFrame(bearing if bearing is not None else scenario.bearing)
    dt = scenario.dt
    n = int(round((scenario.duration if duration is None else duration) / dt))
    followers = scenario.followers
    if controllers is None:
        ctl: Mapping[str, Stepper] = {f: FollowerController(f, scenario.schedule, gains, limits, frame, dt)
                                      for f in followers}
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
            if published is not None and cmd.plan is not None:
                published[f] = cmd.plan
        v0, w0 = scenario.leader.command(t)
        v, w, _ = saturate(v0, w0, *vel[gl], dt, limits)
        new_vel[gl] = (v, w)
        if published is not None:
            published[gl] = (current_plan(gl, t, dt, v0, w0) if teleop else
                             program_plan(gl, scenario.leader, t, n_plan, dt, limits, *vel[gl]))
        for r in poses:
            traj[r][k] = poses[r].as_array()
            cmds[r][k] = new_vel.get(r, (0.0, 0.0))
        if k < n:
            for r in poses:
                vr, wr = new_vel.get(r, (0.0, 0.0))
                poses[r] = arc_step(poses[r], vr, wr, dt)
            vel = {r: new_vel.get(r, (0.0, 0.0)) for r in poses}
    return SimResult(scenario, gains, frame, times, traj, cmds, logs)
