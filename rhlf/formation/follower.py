"""One follower's controller: the per-sample stepping API shared by the simulator and the runtime.

Usage (one instance per follower robot, called once per sampling period, e.g. on every SIP)::

    ctl = FollowerController("R2", schedule, gains="fast", limits=P3DX_LIMITS, bearing="leader", dt=0.1)
    cmd = ctl.step(t, own_pose, {"R1": RobotState(pose_r1, v_r1, w_r1)})
    send(cmd.v, cmd.w)          # m/s, rad/s, already inside the velocity and acceleration limits

Inputs: ``t`` (s, the schedule's clock), the follower's own (estimated) pose, and for each of its leaders
(:attr:`FollowerController.leader_names`) a :class:`~rhlf.formation.desired.RobotState` with the (estimated) pose and
body velocities v, ω. The desired posture comes from SBOS/SSOS; v_d and ω_d come *analytically* from the
leaders' velocities through the same map (see :mod:`rhlf.formation.desired`), and their rates of change by
differencing consecutive samples (used by the `fast` mode's prediction).

Estimate noise: a state (own or a leader's) that carries a pose covariance is smoothed first
(:mod:`rhlf.formation.smoothing`: a Kalman filter per robot, predicted along the velocities it applied), so the
desired posture, its derivative and the tracking error are computed from the filtered poses. An SSOS relation
whose geometry turns near-singular falls back to SBOS on its better-conditioned leader while it stays so, with
hysteresis (:mod:`rhlf.formation.degenerate`). States without covariance are used as they are.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from rhlf.control.law import Gains, Limits, P3DX_LIMITS, Saturated, control_law, saturate, tracking_error
from rhlf.formation.degenerate import SsosGuard
from rhlf.formation.desired import DesiredState, RobotState, desired_covariance, desired_state
from rhlf.formation.graph import Formation, Schedule
from rhlf.control.gains import GainContext, GainPolicy, make_gain_policy
from rhlf.control.geometry import BearingFrame, Pose
from rhlf.formation.smoothing import PoseFilter, VELOCITY_STD, as_covariance
from rhlf.formation.plan import Plan, usable_plans
from rhlf.formation.team import desired_path, planned_path, predict_team
from rhlf.control.predict import closed_loop_commands

#: Bound on the differenced desired accelerations fed to the prediction (m/s², rad/s²).
MAX_DESIRED_RATE = 2.0
#: Horizon (s) of the plan of a follower whose gain policy predicts nothing (constant and paper gains).
PLAN_HORIZON_S = 2.0


@dataclass(frozen=True)
class StepInfo:
    """Everything a step computed: error (e_x m, e_y m, e_θ rad), gains, desired posture and motion, saturation."""

    t: float
    error: np.ndarray
    gains: Gains
    desired: Pose
    v_d: float
    w_d: float
    v_raw: float
    w_raw: float
    saturated: Saturated
    ssos_status: str
    predicted_cost: float | None
    decision_time_s: float
    relation_changed: bool
    fallback_leader: str | None = None


@dataclass(frozen=True)
class Command:
    """Velocity command (v m/s, w rad/s) and the step's details."""

    v: float
    w: float
    info: StepInfo


class FollowerController:
    """Tracking controller of one follower with its gain policy and saturation."""

    def __init__(self, name: str, schedule: Schedule | Formation, gains: str | GainPolicy = "fast",
                 limits: Limits = P3DX_LIMITS, bearing: BearingFrame | str = BearingFrame.LEADER,
                 dt: float = 0.1, leader_limits: Mapping[str, Limits] | None = None,
                 velocity_std: tuple[float, float] = VELOCITY_STD, guard: SsosGuard | None = None) -> None:
        """
        :param name: the follower's robot name.
        :param schedule: formations over time (a single :class:`Formation` holds for ever).
        :param gains: gain mode name (``constant``, ``paper``, ``fast``) or a policy object.
        :param limits: the robot's velocity/acceleration limits (commands are saturated to them).
        :param bearing: SBOS bearing frame, ``leader`` (default) or ``world``.
        :param dt: sampling period (s), used for acceleration limits and predictions.
        :param leader_limits: the other robots' own limits, by name (read at every decision, so the caller
            may fill it as it learns them); a robot not in it is predicted with ``limits``.
        :param velocity_std: uncertainty of the robots' reported velocities over a period (σ m/s, σ rad/s), which
            sets how much the pose filters smooth estimates that carry a covariance.
        :param guard: the near-singular SSOS fallback (default thresholds when None).
        """
        self.schedule = schedule if isinstance(schedule, Schedule) else Schedule.single(schedule)
        if name not in self.schedule.followers:
            raise ValueError(f"{name!r} is not a follower in the schedule (followers: {self.schedule.followers})")
        self.name = name
        self.policy = make_gain_policy(gains, limits) if isinstance(gains, str) else gains
        self.limits = limits
        self.leader_limits = leader_limits if leader_limits is not None else {}
        self.bearing = BearingFrame(bearing)
        self.dt = dt
        self.velocity_std = velocity_std
        self.guard = guard if guard is not None else SsosGuard()
        self._filters: dict[str, PoseFilter] = {}
        self._leader_set = frozenset(self.leader_names)
        self.reset()

    @property
    def leader_names(self) -> tuple[str, ...]:
        """Every robot this follower ever needs the state of, over the whole schedule."""
        names: list[str] = []
        for e in self.schedule.entries:
            for n in e.formation.relations[self.name].leaders:
                if n not in names:
                    names.append(n)
        return tuple(names)

    def reset(self, v: float = 0.0, w: float = 0.0) -> None:
        """Forget history; (v, w) is the command the robot is executing now (m/s, rad/s)."""
        self.policy.reset()
        self._v_prev, self._w_prev = v, w
        self._last: tuple[float, DesiredState, float] | None = None   # (t, desired, since)
        self._states: tuple[float, dict] | None = None                # (t, states) for leader accelerations
        self._plan_inputs: tuple | None = None                         # what plan() needs from the last step
        self._filters.clear()
        self.guard.reset()

    def _smoothed(self, t: float, name: str, st: RobotState) -> RobotState:
        """``st`` with its pose filtered (unchanged without a covariance)."""
        cov = as_covariance(st.cov)
        f = self._filters.get(name)
        if f is None:
            f = self._filters[name] = PoseFilter(self.velocity_std)
        pose = f.update(t, st.pose, cov, st.v, st.w)
        return st if cov is None else RobotState(pose, st.v, st.w, f.covariance)

    def desired(self, t: float, leaders: Mapping[str, RobotState]) -> DesiredState:
        """Desired posture and motion at time t (s) from the leaders' states."""
        return desired_state(self.schedule.relation_at(self.name, t), leaders, self.bearing)

    def step(self, t: float, own: Pose | RobotState, leaders: Mapping[str, RobotState],
             plans: Mapping[str, Plan] | None = None) -> Command:
        """Compute the saturated command for this sample (see the module doc for the inputs).

        ``plans``: the other robots' latest cooperative plans (:mod:`rhlf.formation.plan`, on the clock of t), or
        None when the team exchanges none. With them (an empty mapping included) the `fast` mode predicts its
        leaders along the usable ones (the others at constant velocity), and :meth:`plan` then gives this
        follower's own plan (computed only when asked for, so after the command has gone out).
        """
        raw = leaders
        if isinstance(own, RobotState):
            pose = self._smoothed(t, self.name, own).pose
        else:
            pose = own
        leaders = {r: self._smoothed(t, r, st) if r in self._leader_set else st for r, st in leaders.items()}
        active = self.guard.apply(t, self.schedule.relation_at(self.name, t), self.schedule.formation_at(t), leaders,
                                  self.bearing)
        ds = desired_state(active, leaders, self.bearing)
        noise = self._error_noise(own, active, raw)
        changed = self._last is None or self._last[2] != active.since
        vd_rate = wd_rate = 0.0
        if not changed and t > self._last[0]:
            span = t - self._last[0]
            lim = MAX_DESIRED_RATE
            vd_rate = min(max((ds.v_d - self._last[1].v_d) / span, -lim), lim)
            wd_rate = min(max((ds.w_d - self._last[1].w_d) / span, -lim), lim)
        e = tracking_error(pose, ds.pose)
        t_pred = time.perf_counter()
        predictive = hasattr(self.policy, "horizon_steps")
        path = None
        usable = usable_plans(plans, t)
        if predictive and (plans is not None or getattr(self.policy, "team_prediction", False)):
            path = self._team_path(t, leaders, active, usable)
        t_pred = time.perf_counter() - t_pred if path is not None else 0.0
        ctx = GainContext(e, ds.v_d, ds.w_d, self._v_prev, self._w_prev, self.dt, vd_rate, wd_rate, changed, path,
                          noise)
        decision = self.policy.select(ctx)
        v_raw, w_raw = control_law(e, ds.v_d, ds.w_d, decision.gains)
        v, w, sat = saturate(v_raw, w_raw, self._v_prev, self._w_prev, self.dt, self.limits)
        self._plan_inputs = None if plans is None else (t, ctx, decision.gains, path, leaders, active, usable)
        self._v_prev, self._w_prev = v, w
        self._last = (t, ds, active.since)
        info = StepInfo(t, e, decision.gains, ds.pose, ds.v_d, ds.w_d, v_raw, w_raw, sat, ds.status.value,
                        decision.predicted_cost, decision.decision_time_s + t_pred, changed,
                        self.guard.fallback_leader)
        return Command(v, w, info)

    def plan(self) -> Plan | None:
        """This follower's plan after the last :meth:`step` that was given the team's plans (else None): the
        commands of its law with the chosen gains along the desired path it predicted (from its leaders' plans
        where it had them; else its desired motion extrapolated), starting with the command of that step. Unlike
        the gain decision's path, a change of its relation within the horizon is in it: the plan says where the
        robot will go."""
        if self._plan_inputs is None:
            return None
        t, ctx, gains, path, leaders, active, plans = self._plan_inputs
        if path is not None and self._changes_ahead(t):
            path = self._rolled_path(t, leaders, active, plans, {}, False) or path
        if path is not None:
            vd, wd, inc = path
            pdt = self.policy.pred_dt(self.dt)
        elif hasattr(self.policy, "desired_sequence"):
            (vd, wd), inc, pdt = self.policy.desired_sequence(ctx), None, self.policy.pred_dt(self.dt)
        else:
            n = int(round(PLAN_HORIZON_S / self.dt))
            vd, wd, inc, pdt = np.full(n, ctx.v_d), np.full(n, ctx.w_d), None, self.dt
        vs, ws = closed_loop_commands(ctx.e, vd, wd, gains, dt=pdt, limits=self.limits, v_prev=ctx.v_prev,
                                      w_prev=ctx.w_prev, increments=inc)
        return Plan(self.name, t, pdt, tuple(vs.tolist()), tuple(ws.tolist()))

    def _changes_ahead(self, t: float) -> bool:
        """Whether this follower's relation changes within the policy's horizon from t (s)."""
        end = t + self.policy.horizon_steps(self.dt) * self.policy.pred_dt(self.dt)
        return any(t < s <= end and self.schedule.relation_at(self.name, s).since == s
                   for s in self.schedule.switch_times())

    def _error_noise(self, own: Pose | RobotState, active, leaders: Mapping[str, RobotState]) -> tuple[float, float] | None:
        """(σ m, σ rad) of the noise in the measured tracking error from the estimates' covariances (own pose and
        desired posture; None when no state carries one). The raw estimates' noise, not the filtered poses':
        the filter removes the fast part of the noise, but the slow part, which the loop follows, keeps the
        estimates' spectral density, which is what the gain design's white-noise model needs."""
        own_cov = as_covariance(own.cov) if isinstance(own, RobotState) else None
        if own_cov is None and all(leaders[r].cov is None for r in active.new.leaders if r in leaders):
            return None
        total = desired_covariance(active, leaders, self.bearing)
        if own_cov is not None:
            total = total + own_cov
        return math.sqrt(0.5 * (total[0, 0] + total[1, 1])), math.sqrt(total[2, 2])

    def _team_path(self, t: float, leaders: Mapping[str, RobotState], active,
                   plans: Mapping[str, Plan] | None = None) -> tuple | None:
        """Desired path over the policy's horizon from a roll-out of the team (see :mod:`rhlf.formation.team`),
        the robots with a usable plan along it, the relation in force now held over the horizon."""
        n, pdt = self.policy.horizon_steps(self.dt), self.policy.pred_dt(self.dt)
        last, self._states = self._states, (t, leaders)
        guarded = active if self.guard.fallback_leader is not None else None
        if plans:
            fast = planned_path(self.schedule, self.name, t, leaders, plans, n, pdt, self.bearing, self.limits,
                                guarded, self.leader_limits)
            if fast is not None:
                return fast
        rates = {}
        if last is not None and t > last[0] and getattr(self.policy, "predict_leader", False):
            span = t - last[0]
            for r, st in leaders.items():
                old = last[1].get(r)
                if old is not None:
                    lim = self.leader_limits.get(r, self.limits)
                    a, al = lim.a_max, lim.alpha_max
                    rates[r] = (min(max((st.v - old.v) / span, -a), a), min(max((st.w - old.w) / span, -al), al))
        return self._rolled_path(t, leaders, active, plans, rates, True)

    def _rolled_path(self, t: float, leaders: Mapping[str, RobotState], active, plans, rates, hold: bool):
        """:func:`desired_path` after :func:`predict_team` (None where a leader's state is missing)."""
        n, pdt = self.policy.horizon_steps(self.dt), self.policy.pred_dt(self.dt)
        needed = active.new.leaders + (active.old.leaders if active.old is not None else ())
        if not hold:
            needed += tuple(r for r in self.leader_names if r not in needed)
        predicted = predict_team(self.schedule, t, leaders, needed, n, pdt, self.bearing, self.limits,
                                 rates=rates, robot_limits=self.leader_limits, plans=plans)
        if not all(r in predicted for r in needed):
            return None
        guarded = active if self.guard.fallback_leader is not None else None
        return desired_path(self.schedule, self.name, t, predicted, n, pdt, self.bearing, guarded, hold)
