"""The per-cycle decisions of the agents, without threads or I/O: what to command after each SIP.

:class:`FollowerCore` wraps :class:`rhlf.formation.follower.FollowerController`: it checks that it may move (started,
own pose initialised, every leader of the active relation fresh and not down), then steps the controller;
otherwise it holds (commands zero) and says why. Until it has tracked its leaders (after the start, and after a
resume, while their agents may not have reported theirs yet) it goes as soon as the data are usable. Once it
has tracked them, a leader's postures missing or stale for ``LATCH_AFTER_S`` (the leader's agent restarted or
suspended), or a leader down (stopped, its link lost, exited), latch a hold (:attr:`Decision.latch`: the agent
pauses the schedule there) that only the group server's resume ends, even when the postures come back (the
reason then says so); a posture late by less than that (bus jitter) holds it only while it is late. It goes
on from a reset controller (so the acceleration limits start from the robot's real speed).

:class:`LeaderCore` is the group leader: the scenario's program, a trajectory file (both a
:class:`rhlf.formation.leader.LeaderProgram`) or teleoperation (a stream of ``teleop`` commands from the group server
with a dead-man: when no sample arrived for ``teleop_timeout_s``, measured on the agent's own monotonic clock
from the sample's arrival, the leader stops), saturated to the robot's limits. After a resume the program's
command ramps in from zero over ``resume_ramp_s``.

Both cores latch a stop (:meth:`stop`, state ``stopped``) or a hold (:meth:`hold`, state ``holding``: the
group server went silent) until :meth:`resume`.

Both return a :class:`Decision`; the agent sends ``(v, w)`` and logs the rest. Time ``t`` is the team clock (s);
``t0`` is the team time at which schedule time 0 falls (set by the group server's ``start``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from rhlf.control import predict_jit
from rhlf.control.law import Limits, P3DX_LIMITS, saturate
from rhlf.formation.follower import FollowerController
from rhlf.formation.graph import Schedule
from rhlf.control.gains import FastGains
from rhlf.control.geometry import BearingFrame, Pose
from rhlf.formation.desired import RobotState
from rhlf.formation.leader import LeaderProgram
from rhlf.formation.plan import LEADER_PLAN_S, Plan, current_plan, program_plan

from .team_state import DOWN_STATES, TeamView

#: A follower that has tracked its leaders latches its hold (until the server's resume) when their data have
#: been unusable this long (s of team time; twice the default stale limit, so a late posture under bus jitter
#: holds it only as long as it is late), or at once when a leader says it is down.
LATCH_AFTER_S = 1.0


@dataclass
class Decision:
    """A cycle's outcome: command (m/s, rad/s), agent state, reason for holding, and the logged details."""

    v: float
    w: float
    state: str
    reason: str = ""
    row: dict = field(default_factory=dict)
    latch: bool = False
    """This cycle latched a hold that only a resume ends (the agent pauses the schedule)."""


class FollowerCore:
    """One follower's cycle: hold or track (see the module docstring)."""

    def __init__(self, name: str, schedule: Schedule, gains: str, limits: Limits = P3DX_LIMITS,
                 bearing: BearingFrame | str = BearingFrame.LEADER, dt: float = 0.1,
                 error_noise: tuple[float, float] | None = None) -> None:
        """
        :param gains: ``constant``, ``paper`` or ``fast``.
        :param error_noise: for ``fast``: the noise (σ m, σ rad) of the measured tracking error, which the
            noise-aware `fast` design (:class:`rhlf.control.gains.FastGains` ``error_noise``) weighs against speed;
            None: the plain `fast` design.
        """
        self.name = name
        self.gains = gains
        self.limits = limits
        self.leader_limits: dict[str, Limits] = {}
        """The other robots' own limits as their postures tell them (the controller predicts them with these)."""
        self.bearing = BearingFrame(bearing)
        self.dt = dt
        self.error_noise = error_noise
        self.controller = self._controller(schedule)
        if predict_jit.AVAILABLE:       # loaded now, not in the first cycle that predicts leaders by their plans
            predict_jit.path_kernel()
        self.t0: float | None = None
        self.stopped_reason: str | None = None
        self.stopped_state = "stopped"
        self._holding = True
        self._tracked = False
        """The controller has tracked the leaders since the start or resume: from then on missing data latch a
        hold (until then the leaders' agents may not have reported their own start or resume yet)."""
        self._data_hold = False
        self._problem_since: float | None = None
        self.latch_after_s = LATCH_AFTER_S
        self._tracking = False
        self._last_cmd = (0.0, 0.0)

    @property
    def schedule(self) -> Schedule:
        return self.controller.schedule

    def _controller(self, schedule: Schedule) -> FollowerController:
        policy = self.gains
        if self.gains == "fast" and self.error_noise is not None:
            policy = FastGains(limits=self.limits, error_noise=tuple(self.error_noise))
        return FollowerController(self.name, schedule, policy, self.limits, self.bearing, self.dt,
                                  leader_limits=self.leader_limits)

    def set_schedule(self, schedule: Schedule) -> None:
        """Replace the formation schedule (a formation change from the group server)."""
        self.controller = self._controller(schedule)
        self._holding = True

    def leaders_at(self, t_sched: float) -> tuple[str, ...]:
        """The leaders of the relation in force at schedule time t_sched (s)."""
        return self.schedule.relation_at(self.name, max(t_sched, 0.0)).new.leaders

    def decide(self, t: float, own: Pose | RobotState | None, v_meas: float, w_meas: float,
               team: TeamView, late_s: float = 0.0) -> Decision:
        """The command for the cycle at team time t (s), given the own pose estimate (None: not initialised;
        a state with the estimate's covariance and the measured velocities lets the controller weigh it);
        ``late_s``: how late (s) this cycle ran, for the leaders' staleness (:meth:`TeamView.problem`)."""
        if self.stopped_reason is not None:
            if self._data_hold and self.t0 is not None and team.problem(self.leaders_at(t - self.t0), t) is None:
                return self._hold(self.stopped_state, f"{self.stopped_reason} (the leaders' postures are back)")
            return self._hold(self.stopped_state, self.stopped_reason)
        if self.t0 is None:
            return self._hold("waiting", "waiting for the group server's start")
        if own is None:
            return self._hold("waiting", "own pose not initialised (no camera fix yet)")
        ts = t - self.t0
        leaders = self.leaders_at(ts)
        problem = team.problem(leaders, t, late_s)
        if problem is not None:
            if self._problem_since is None:
                self._problem_since = t
            down = any((team.state(r) or ("",))[0] in DOWN_STATES for r in leaders)
            if not self._tracked or (t - self._problem_since < self.latch_after_s - 1e-9 and not down):
                return self._hold("holding", problem)
            self.hold(f"{problem}: holding until the group server's resume")
            self._data_hold = True
            d = self._hold("holding", self.stopped_reason)
            d.latch = True
            return d
        self._problem_since = None
        if self._holding:
            self.controller.reset(v_meas, w_meas)
            self._holding = False
        self._tracked = True
        names = self.controller.leader_names
        plans = {r: p.shifted(-self.t0) for r, p in team.plans(names).items()}
        cmd = self.controller.step(ts, own, team.states_at(names, t), plans=plans)
        i = cmd.info
        self._last_cmd = (cmd.v, cmd.w)
        row = {"e_x": float(i.error[0]), "e_y": float(i.error[1]), "e_theta": float(i.error[2]),
               "k_x": i.gains.k_x, "k_theta": i.gains.k_theta, "k_y": i.gains.k_y, "x_d": i.desired.x,
               "y_d": i.desired.y, "theta_d": i.desired.theta, "v_d": i.v_d, "w_d": i.w_d,
               "decision_time_s": i.decision_time_s}
        self._tracking = True
        return Decision(cmd.v, cmd.w, "running", "", row)

    def plan(self) -> Plan | None:
        """The cooperative plan of the last cycle on the team clock (None unless it tracked), to publish after
        the command went out."""
        plan = self.controller.plan() if self._tracking else None
        return plan.shifted(self.t0) if plan is not None else None

    def _hold(self, state: str, reason: str) -> Decision:
        self._holding = True
        self._tracking = False
        self._last_cmd = (0.0, 0.0)
        return Decision(0.0, 0.0, state, reason)

    def stop(self, reason: str, state: str = "stopped") -> None:
        """Stop for good (until :meth:`resume`), reporting ``state``."""
        self.stopped_reason, self.stopped_state = reason, state
        self._data_hold = False

    def hold(self, reason: str) -> None:
        """Hold (state ``holding``) until :meth:`resume`; a stop already in force stays."""
        if self.stopped_reason is None:
            self.stop(reason, "holding")

    def resume(self) -> None:
        """Go on: as at the start, as soon as the leaders' data are usable (their agents resume too)."""
        self.stopped_reason, self.stopped_state = None, "stopped"
        self._data_hold = self._tracked = False
        self._problem_since = None


class LeaderCore:
    """The group leader's cycle: program, trajectory file or teleoperation (see the module docstring)."""

    def __init__(self, name: str, program: LeaderProgram | None, limits: Limits, dt: float = 0.1,
                 teleop_timeout_s: float = 0.5, end_s: float | None = None, resume_ramp_s: float = 1.0) -> None:
        self.name = name
        self.program = program
        self.limits = limits
        self.dt = dt
        self.teleop_timeout_s = teleop_timeout_s
        self.resume_ramp_s = resume_ramp_s
        self.end_s = end_s if end_s is not None else (program.end if program is not None else math.inf)
        self.t0: float | None = None
        self.stopped_reason: str | None = None
        self.stopped_state = "stopped"
        self._teleop: tuple[float, float, float] | None = None   # (arrival s, v, w)
        self._prev = (0.0, 0.0)
        self._ramp_start: float | None = None
        self._ramp_pending = False
        self._plan_inputs: tuple | None = None

    def teleop(self, arrival: float, v: float, w: float) -> None:
        """A teleoperation sample (m/s, rad/s) that arrived at ``arrival`` (s, the agent's monotonic clock)."""
        self._teleop = (arrival, v, w)

    def _teleop_command(self, mono: float) -> tuple[float, float, str, str]:
        """(v, w, state, reason) of the teleop stream at ``mono`` (s): the dead-man stops a silent stream."""
        if self._teleop is None:
            return 0.0, 0.0, "holding", "waiting for the teleoperation stream"
        age = mono - self._teleop[0]
        if age > self.teleop_timeout_s:
            return 0.0, 0.0, "holding", (f"teleoperation stream silent for {age:.2f} s (dead-man after "
                                         f"{self.teleop_timeout_s:g} s)")
        return self._teleop[1], self._teleop[2], "running", ""

    def _ramp(self, t: float) -> float:
        """The program's scale after a resume: 0 at the resume, 1 after ``resume_ramp_s``."""
        if self._ramp_pending:
            self._ramp_start, self._ramp_pending = t, False
        if self._ramp_start is None or self.resume_ramp_s <= 0:
            return 1.0
        k = (t - self._ramp_start) / self.resume_ramp_s
        if k >= 1.0:
            self._ramp_start = None
        return min(max(k, 0.0), 1.0)

    def decide(self, t: float, v_meas: float, w_meas: float, mono: float | None = None) -> Decision:
        """The command at team time t (s); ``mono`` (s, the agent's monotonic clock; default t) dates the
        teleoperation stream."""
        if self.stopped_reason is not None:
            self._prev = (0.0, 0.0)
            return Decision(0.0, 0.0, self.stopped_state, self.stopped_reason)
        if self.t0 is None:
            self._prev = (v_meas, w_meas)
            return Decision(0.0, 0.0, "waiting", "waiting for the group server's start")
        ts = t - self.t0
        state, reason, prev = "running", "", self._prev
        if self.program is None:
            v, w, state, reason = self._teleop_command(t if mono is None else mono)
            self._plan_inputs = (t, v, w) if state == "running" else None
        else:
            if ts > self.end_s + 1e-9:
                self.stopped_reason = f"trajectory finished at {self.end_s:g} s"
                self._prev = (0.0, 0.0)
                return Decision(0.0, 0.0, "stopped", self.stopped_reason)
            v, w = self.program.command(ts)
            k = self._ramp(t)
            v, w = k * v, k * w
            self._plan_inputs = (ts, prev, k)
        v, w, _ = saturate(v, w, *self._prev, self.dt, self.limits)
        self._prev = (v, w)
        return Decision(v, w, state, reason)

    def plan(self) -> Plan | None:
        """The cooperative plan of the last cycle on the team clock (None when it did not drive): the program's
        next commands saturated from the command before it, or a teleoperated leader's current command."""
        inputs, self._plan_inputs = self._plan_inputs, None
        if inputs is None:
            return None
        if self.program is None:
            return current_plan(self.name, *inputs[:1], self.dt, *inputs[1:])
        ts, prev, k = inputs
        return program_plan(self.name, self.program, ts, int(round(LEADER_PLAN_S / self.dt)), self.dt, self.limits,
                            *prev, scale=k).shifted(self.t0)

    def stop(self, reason: str, state: str = "stopped") -> None:
        """Stop (until :meth:`resume`), reporting ``state``."""
        self.stopped_reason, self.stopped_state = reason, state

    def hold(self, reason: str) -> None:
        """Hold (state ``holding``) until :meth:`resume`; a stop already in force stays."""
        if self.stopped_reason is None:
            self.stop(reason, "holding")

    def resume(self) -> None:
        """Go on; the program ramps in over ``resume_ramp_s``."""
        if self.stopped_reason is not None:
            self._ramp_pending = True
        self.stopped_reason, self.stopped_state = None, "stopped"
