"""One robot's agent: the aria_link client on its port, the pose estimator, the bus, and the control loop.

As in the paper's Section 3.1, each robot's computer runs a thread for communication with the server (the
bus's delivery thread, which feeds camera fixes, the team's postures, formation changes and commands) and
one for control. Control is driven by SIP arrival: by default each cycle runs in the client's reader thread
the moment the SIP is parsed (``AgentSettings.control_in_reader``), and the agent's own control thread runs
the cycles of SIPs lost on the link on the estimator's prediction. Per SIP the cycle

1. feeds the odometry (the SIP's continuous pose, m and rad) to the :class:`~rhlf.estimation.estimator.PoseEstimator`,
2. asks its core (:class:`~rhlf.runtime.cores.FollowerCore` or :class:`~rhlf.runtime.cores.LeaderCore`)
   for the command, and sends it with ``set_velocity`` (zero while holding),
3. publishes the robot's posture estimate with the SIP's measured (v, ω) on the bus, and its cooperative plan
   (:mod:`rhlf.formation.plan`: a leader's program or current command, a follower's predicted commands),
4. writes a row to the run log and counts the cycle (the lock-step driver of the demo waits on it).

Steps 3 and 4 never wait for I/O: messages go to the bus through the agent's outbox
(:class:`~rhlf.runtime.outbox.QueuedPublisher`, a bounded queue and a writer thread) and rows to the
:class:`~rhlf.runtime.runlog.RunLog`'s own writer thread; a full queue drops (and counts) rather than blocks.

Safety: every exit path (:meth:`close`, an exception in the control thread) stops the robot through the
client's ``close`` (velocity zero, motors off, CLOSE) and tells the team (state ``exited``). A lost link
is reported at once (state ``link_lost``) and, when the client reconnects, the robot stays stopped until
the group server sends ``resume``. Formation changes and commands are accepted only from the configured
group server; everything else is logged and dropped.

Liveness (:mod:`rhlf.runtime.liveness`): when no heartbeat of the group server arrived for
``server_timeout_s`` (the agent's own monotonic clock), the robot stops and holds (state ``holding``, with
the reason), the leader's as every other. A stop, a hold or a lost link pauses the schedule: the agent
reports the schedule time it paused at (``paused_at``), and only an explicit ``resume`` of the server in
force moves it again; a resume of the whole team shifts the schedule's origin (``t0``), so that the schedule
continues where it paused (a resume of one robot, or of robots held while the group leader drives, rejoins
them to the running team's schedule). A follower whose leaders' postures go missing, stale or down once it
tracks them holds the same way (:class:`~rhlf.runtime.cores.FollowerCore`), and their return does not end
the hold: the server's resume does. Commands are
checked against replay (epoch, sequence number, time stamp). Team time is this computer's clock corrected by
the offset measured from the heartbeat exchange: postures go out, and the start and camera fixes come in, on
team time.

Preflight (:meth:`RobotAgent.preflight_problems`, reported every second as a ``preflight`` message): the
clock offset within ``max_clock_offset_s``. The offset is that of the exchange with the smallest round trip
among the latest 256 (NTP's clock filter), and its bound is half that round trip (the most the path's
asymmetry can explain): refused when the offset is beyond the limit by more than the bound; while the bound is
wider than the limit the preflight waits for up to ``CLOCK_PATIENCE`` exchanges (one-way jitter leaves some
exchange nearly undelayed), then a bus too slow to tell is logged and left to chrony. Also the server's
configuration hash and code version equal to this agent's, the battery above the robot's CONFIG low-battery
level. The agent refuses a ``start`` or ``resume`` while any check fails; during the run, a battery under that
level for ``battery_low_for_s`` stops the robot and asks the server to stop the team.
"""
from __future__ import annotations

import logging
import math
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Callable

from aria_link.client.state import LinkState

from rhlf.control.law import Limits, P3DX_LIMITS
from rhlf.estimation.config import EstimatorConfig
from rhlf.estimation.estimator import PoseEstimator
from rhlf.formation.graph import FormationError
from rhlf.control.geometry import BearingFrame, Pose
from rhlf.formation.desired import RobotState
from rhlf.formation.leader import LeaderProgram

from .bus import TeamBus
from .bus_keys import agent_interest, leaders_over
from .calibration_store import CalibrationSession, CalibrationSettings, CalibrationStoreError
from .cores import Decision, FollowerCore, LeaderCore
from .guard import AgentGuard
from .limits import describe, limits_body, limits_from_body
from .liveness import ClockOffset, ServerWatch
from .messages import (Message, MessageError, authorised, fix_args, plan_body, posture_body, telemetry_control,
                       telemetry_fix, telemetry_sip)
from .observer import RunObserver
from .outbox import OUTBOX_SIZE, QueuedPublisher
from .runlog import RunLog
from .schedule_msg import schedule_entries, schedule_from_dict
from .team_state import TeamView

log = logging.getLogger(__name__)

#: Clock exchanges the preflight waits for, while the quickest one cannot bound the offset to
#: ``max_clock_offset_s``, before it leaves the offset to chrony (a jittery bus's quickest exchange of a few
#: dozen is nearly free of its delay; a bus slow in every exchange cannot tell).
CLOCK_PATIENCE = 32

#: An agent whose first accepted ``start`` puts schedule time 0 this long (s) in the past joins a team that is
#: already running (it was restarted, or started late): it holds until the operator's resume instead of
#: driving off on its own.
JOIN_LATE_S = 2.0
PREFLIGHT_GRACE_S = 3.0
"""Checks that have only not happened yet (no heartbeat, no SIP) are logged when they last this long (s)."""
PREFLIGHT_WAITING = ("not measured yet", "no data from the robot yet")


@dataclass
class AgentSettings:
    """Timing and behaviour of an agent (s)."""

    stale_after_s: float = 0.5
    dt: float = 0.1
    server_id: str = "server"
    camera_ids: tuple[str, ...] = ()
    """Camera workstations whose ``fix`` messages the agent accepts besides the server's."""
    lockstep_wait_s: float = 0.0
    """Wall time a follower waits for its leaders' postures of the same SIP time (0 in a lab: use the latest;
    > 0 in the lock-step demo, which makes the run independent of thread timing)."""
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    calibration: CalibrationSettings | None = None
    """Learn the robot's odometry and marker calibration, starting from and keeping it in this store (the
    estimator's calibration states; see :mod:`rhlf.runtime.calibration_store`); None: the plain estimator."""
    control_in_reader: bool = True
    """Run each SIP's cycle in the client's reader thread, right where the SIP is parsed (no hand-over to
    another thread, which costs up to a few ms under load); False: in the agent's control thread. Either way
    the control thread runs the cycles of lost SIPs."""
    outbox_size: int = OUTBOX_SIZE
    """Messages the agent's bus outbox holds (:class:`~rhlf.runtime.outbox.QueuedPublisher`: the control
    cycle never waits for the bus; when full, the oldest posture is dropped and counted); 0: publish in the
    calling thread."""
    telemetry: bool = True
    """Publish a ``telemetry`` message every cycle (the run-log row and the decoded SIP) and at each judged
    camera fix, for observers such as ``rhlf view`` (no agent or server subscribes to it); through the outbox,
    so it never waits, and a full outbox drops it first."""
    missed_sip_after_s: float | None = 0.15
    """Run a cycle on the estimator's prediction when no SIP came and no cycle ended for this long (s of the
    client's timer clock, ``robot.timer``: monotonic, so a stepped wall clock changes nothing); None: never (the
    lock-step driver calls :meth:`RobotAgent.cycle_without_sip` instead)."""
    server_timeout_s: float = 0.5
    """Hold when no heartbeat of the group server arrived for this long (s, monotonic)."""
    command_window_s: float = 1.0
    """A command's (and a new server epoch's) time stamp must be this close to team time (s)."""
    max_clock_offset_s: float = 0.01
    """Preflight: the measured clock offset to the server must be at most this (s)."""
    config_hash: str = ""
    code_version: str = ""
    battery_low_for_s: float = 1.0
    """During the run, a battery under the CONFIG's low-battery level this long (s) stops the team."""
    report_period_s: float = 1.0
    """Status and preflight messages are repeated this often (s) besides on every change."""
    avoidance: bool = False
    """Run the safety layer on the robot's sonar (:mod:`rhlf.runtime.guard`): commands scaled by the time to
    collision, a stop at the stop distance, a deflection; the postures then carry the robot's room report."""
    machine: str = field(default_factory=socket.gethostname)


@dataclass(frozen=True)
class _Predicted:
    """Stands in for a lost SIP: time (s), no odometry, the last measured v (m/s) and w (rad/s)."""

    t: float
    pose: None
    v: float
    w: float


class RobotAgent:
    """An agent for one robot (leader or follower) on an open :class:`aria_link.client.robot.Robot`."""

    def __init__(self, name: str, robot, bus: TeamBus, core: FollowerCore | LeaderCore,
                 settings: AgentSettings | None = None, runlog: RunLog | None = None,
                 truth: Callable[[], tuple[float, float, float]] | None = None,
                 initial_pose: Pose | None = None, observer: RunObserver | None = None) -> None:
        """
        :param observer: told of every cycle, camera fix and event (a recorder: :mod:`rhlf.runtime.observer`).
        :param robot: a connected client (``Robot.connect(...)``); the agent owns it and closes it.
        :param initial_pose: world pose (m, rad) to start the estimator from at the first SIP, for a team
            without a camera (robots placed by hand); otherwise the first camera fix initialises it.
        :param core: what to decide each cycle; a FollowerCore makes this robot a follower.
        :param truth: optional true pose source (emulator) for the log only.
        """
        self.name = name
        self.robot = robot
        self.settings = settings or AgentSettings()
        self.bus = QueuedPublisher(bus, self.settings.outbox_size, name) if self.settings.outbox_size else bus
        self._direct_bus = bus
        """The endpoint itself, for the clock exchange's reply, sent from the bus's own thread at once (through
        the outbox its time stamp would wait in the queue)."""
        self.core = core
        self.runlog = runlog
        self.observer = observer
        self.truth = truth
        self.initial_pose = initial_pose
        self.role = "follower" if isinstance(core, FollowerCore) else "leader"
        self.calibration = (CalibrationSession(self.settings.calibration, robot, self.settings.estimator)
                            if self.settings.calibration is not None else None)
        self.estimator = PoseEstimator(self.calibration.estimator_config if self.calibration is not None
                                       else self.settings.estimator)
        clock = robot.clock
        self._mono = clock.now if clock.is_virtual else time.monotonic
        """The agent's monotonic clock (s) for arrival times: virtual time in a virtual run."""
        self.team = TeamView(self.settings.stale_after_s, self._mono)
        self.nearby = TeamView(self.settings.stale_after_s, self._mono)
        """The teammates the server's ``neighbours`` messages name (for the safety layer)."""
        self.clock_offset = ClockOffset()
        self.watch = ServerWatch(self.settings.server_timeout_s, self.settings.command_window_s, self._mono,
                                 self.team_now)
        self.paused_at: float | None = None
        """Schedule time (s) at which a stop or hold paused the schedule; None while it runs."""
        self._team_stop = False
        self._server_hold = False
        self._battery_low_since: float | None = None
        self._last_status = -math.inf
        self._last_report = -math.inf
        self._report_problems: list[str] | None = None
        self._warned_problems: list[str] = []
        self._created_mono = self._mono()
        self._refused = ""
        self._offset_unsure = False
        self.state = "starting"
        self.reason = ""
        self.cycles = 0
        self.events: list[tuple[float, str]] = []
        self.latencies_s: deque[float] = deque(maxlen=100_000)
        """Wall time (s) from the serial read returning each SIP's last byte to its command written, the latest
        100 000 cycles."""
        self._seq = 0
        self._cond = threading.Condition()
        self._cycle_lock = threading.Lock()
        self._pending = None
        self._pending_wall = 0.0
        self._stop = threading.Event()
        self._link_was_lost = False
        self._residual = (0.0, 0.0)
        self._last_sip = None
        self._sip_arrived = 0.0  # robot.timer time of the latest SIP's arrival
        self._cycle_done = 0.0   # robot.timer time the latest cycle ended
        self.missed_sips = 0
        """Cycles run on the prediction because a SIP was lost."""
        self._closed = False
        self.error: BaseException | None = None
        self.guard = AgentGuard(name, robot.profile, core.limits, self._event) if self.settings.avoidance else None
        self._listen_to_leaders()
        bus.subscribe("posture", self._on_posture)
        bus.subscribe("plan", self._on_plan)
        bus.subscribe("status", self._on_status)
        bus.subscribe("fix", self._on_fix)
        bus.subscribe("formation", self._on_formation)
        bus.subscribe("command", self._on_command)
        self._limits_body = limits_body(core.limits)
        self._event(f"limits {describe(core.limits)}")
        bus.subscribe("heartbeat", self._on_heartbeat)
        bus.subscribe("neighbours", self._on_neighbours)
        robot.add_listener(self._on_sip)
        robot.add_link_listener(self._on_link)
        robot.enable_motors()
        self._thread = threading.Thread(target=self._control_main, name=f"agent-{name}", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ bus input
    def _authorised(self, msg: Message) -> bool:
        why = authorised(msg, self.settings.server_id, self.settings.camera_ids)
        if why is not None:
            self.bus.reject(f"{msg.kind}/{msg.sender}", f"{self.name}: {why}")
            return False
        return True

    def _on_posture(self, msg: Message) -> None:
        if msg.sender != self.name and self._authorised(msg):
            self.team.on_posture(msg)
            if isinstance(self.core, FollowerCore) and msg.body.get("limits") is not None:
                self._learn_limits(msg.sender, limits_from_body(msg.body["limits"]))

    def _on_plan(self, msg: Message) -> None:
        if msg.sender != self.name and isinstance(self.core, FollowerCore) and self._authorised(msg):
            self.team.on_plan(msg)

    def _learn_limits(self, robot: str, lim: Limits) -> None:
        """Predict ``robot`` with its own limits from now on."""
        if self.core.leader_limits.get(robot) != lim:
            self.core.leader_limits[robot] = lim
            self._event(f"{robot}'s limits: {describe(lim)}")

    def _on_status(self, msg: Message) -> None:
        if msg.sender != self.name and self._authorised(msg):
            self.team.on_status(msg)

    def _on_fix(self, msg: Message) -> None:
        b = msg.body
        if b["robot"] != self.name or not self._authorised(msg):
            return
        est = self.settings.estimator
        # a camera workstation's own fix carries its latency (calibration learns it per camera); the server's: ""
        camera = msg.sender if msg.sender in self.settings.camera_ids else None
        t_image, *rest = fix_args(b, est.fix_std_m, est.fix_std_rad)
        outcome = self.estimator.add_fix(t_image - self.clock_offset.offset_s, *rest, camera=camera)   # on this clock
        if self.observer is not None:
            self.observer.fix(self, self.team_now(), b, msg.sender, outcome)
        if self.settings.telemetry:
            self._publish_telemetry(self.team_now(), {"fix": telemetry_fix(b, msg.sender, outcome)})

    def _on_neighbours(self, msg: Message) -> None:
        if msg.body["target"] == self.name and self._authorised(msg):
            self.nearby.on_neighbours(msg)

    def _on_formation(self, msg: Message) -> None:
        if not self._authorised(msg) or not isinstance(self.core, FollowerCore):
            return
        try:
            schedule = schedule_from_dict(msg.body["schedule"])
            if self.name not in schedule.followers:
                raise FormationError(f"{self.name} is not a follower in it")
        except (FormationError, ValueError) as exc:
            self.bus.reject(f"formation/{msg.sender}", f"{self.name}: unusable formation schedule: {exc}")
            return
        if schedule != self.core.schedule:
            with self._cycle_lock:          # not in the middle of a cycle
                self.core.set_schedule(schedule)
            self._listen_to_leaders()
            self._event(f"new formation schedule from {msg.sender}")
            self._last_status = -math.inf       # the status says so in the next cycle

    def _listen_to_leaders(self) -> None:
        """Receive from the bus what is addressed to this robot, the server's team-wide messages and the
        postures, states and plans of every leader this robot follows anywhere in its schedule (so a formation
        switch needs no new subscription), nothing else (:mod:`rhlf.runtime.bus_keys`); the safety layer's other
        teammates come addressed to it (the server's ``neighbours``)."""
        leaders = leaders_over(self.core.schedule, self.name) if isinstance(self.core, FollowerCore) else ()
        self._direct_bus.set_interest(agent_interest(self.name, leaders))

    # ------------------------------------------------------------------ the group server
    def team_now(self) -> float:
        """Team time (s): this computer's clock corrected by the offset measured to the server."""
        return self.robot.clock.now() + self.clock_offset.offset_s

    def _on_heartbeat(self, msg: Message) -> None:
        t4 = self.robot.clock.now()
        if not self._authorised(msg):
            return
        if not self._server_hold and self.core.t0 is not None:
            # a silence the control cycle's check would have caught had it run (this agent was stopped in the
            # middle of a cycle, then continued): whoever was silent, the agent was out of touch that long
            self._hold_for_server(self.watch.gap_lost())
        before = self.watch.epoch
        why = self.watch.heartbeat(msg, holding=self.core.stopped_reason is not None)
        if why is not None:
            self.bus.reject(f"heartbeat/{msg.sender}", f"{self.name}: {why}")
            return
        if self.watch.epoch != before:
            self._event(f"following group server epoch {self.watch.epoch}"
                        + (f" (was {before})" if before is not None else ""))
            self._last_status = self._last_report = -math.inf     # tell the new server at once
        echo = msg.body.get("echo", {}).get(self.name)
        if echo is not None:
            n = self.clock_offset.samples
            if self.clock_offset.reply(echo[0], echo[1], msg.t, t4) is not None and (n + 1 in (1, 10, 100)
                                                                                     or (n + 1) % 1000 == 0):
                best = self.clock_offset.best()
                log.info("%s: clock offset to the server %+.2f ± %.2f ms (quickest round trip %.2f ms, %d exchanges)",
                         self.name, 1e3 * best.offset_s, 1e3 * best.bound_s, 1e3 * best.delay_s,
                         self.clock_offset.samples)
        self._publish_probe()

    def _publish_probe(self) -> None:
        t1 = self.robot.clock.now()
        self.clock_offset.probe_sent(t1)
        self._seq += 1
        try:
            self._direct_bus.publish(Message("clock", self.name, self._seq, t1, {"robot": self.name}))
        except MessageError as exc:  # pragma: no cover - the body is built here
            log.warning("%s: clock message not sent: %s", self.name, exc)

    def _check_late(self) -> float:
        """How late (s, monotonic) this cycle runs: once a cycle ended, the next is due within
        ``missed_sip_after_s`` (the control thread's cycle on the prediction; ``dt`` in the lock-step), plus half
        a period for timer wake-ups. 0 for the first cycle. Later means this process was starved (or frozen), so
        messages that came meanwhile may still wait for their bus callbacks."""
        if not self.cycles:
            return 0.0
        due = self.settings.missed_sip_after_s or self.settings.dt
        return max(self.robot.timer.now() - self._cycle_done - due - 0.5 * self.settings.dt, 0.0)

    def _check_server(self, late_s: float) -> None:
        """Hold when the server has gone silent, or this agent was out of touch (once per loss); ``late_s``: this
        check's lateness (s), counted only once the run started (before it nothing moves)."""
        if not self._server_hold:
            self._hold_for_server(self.watch.lost(late_s if self.core.t0 is not None else 0.0))

    def _hold_for_server(self, why: str | None) -> None:
        if why is not None:
            self._server_hold = True
            self._pause(f"{why}: holding until the server's resume", "holding")

    def _pause(self, reason: str, state: str, paused_at: float | None = None) -> None:
        """Stop (``stopped``) or hold (``holding``) until a resume; the schedule pauses here, or at
        ``paused_at`` (s of schedule time: the team's, for an agent joining a paused team)."""
        if self.core.t0 is not None and self.paused_at is None:
            self.paused_at = max(self.team_now() - self.core.t0, 0.0) if paused_at is None else paused_at
        if state == "holding":
            self.core.hold(reason)
        else:
            self.core.stop(reason, state)
        self._event(reason if self.paused_at is None else f"{reason} (schedule paused at {self.paused_at:.2f} s)")

    def _refuse(self, what: str, problems: list[str]) -> None:
        text = f"{what} refused: " + "; ".join(problems)
        if text != self._refused:
            self._refused = text
            self._event(text)
            log.warning("%s: %s", self.name, text)

    def _resume(self, msg: Message) -> None:
        if self._link_was_lost and self.robot.link_state is not LinkState.CONNECTED:
            self._refuse("resume", [f"{self.name} on {self.settings.machine}: the link to the robot is not back yet "
                                    f"({self.robot.link_state.value}): resume again once its agent reports it back"])
            return
        problems = self.preflight_problems()
        if problems:
            self._refuse("resume", problems)
            return
        self._link_was_lost = False
        moved = ""
        if self.core.t0 is not None and msg.body.get("t0") is not None:    # the team paused: continue from there
            self.core.t0 = float(msg.body["t0"])
            moved = f": schedule time 0 now at {self.core.t0:.2f} s"
        self.paused_at = None
        self._server_hold = self._team_stop = False
        self._battery_low_since = None
        self.core.resume()
        try:
            self.robot.enable_motors()
        except Exception:  # noqa: BLE001 - a closed client just stays stopped
            pass
        self._event("resume command" + moved)

    def _on_command(self, msg: Message) -> None:
        b = msg.body
        if b["target"] not in ("*", self.name) or not self._authorised(msg):
            return
        why = self.watch.command(msg)
        if why is not None:
            self.bus.reject(f"command/{msg.sender}", f"{self.name}: {why}")
            return
        action = b["action"]
        if action == "start":
            if self.core.t0 is None:
                problems = self.preflight_problems()
                if problems:
                    self._refuse("start", problems)
                    return
                self.core.t0 = float(b["t0"])
                late_s = self.team_now() - self.core.t0
                if late_s > JOIN_LATE_S:
                    team_pause = b.get("paused_at")
                    self._pause(f"joined a team already running at schedule time {late_s:.1f} s"
                                + (f", paused at {team_pause:.2f} s" if team_pause is not None else "")
                                + ": holding until a resume", "holding", team_pause)
                else:
                    self._event("start (schedule time 0)")
        elif action == "stop":
            self._pause(f"stop command from {msg.sender}", "stopped")
        elif action == "resume":
            self._resume(msg)
        elif action == "teleop" and isinstance(self.core, LeaderCore):
            self.core.teleop(self._mono(), float(b["v"]), float(b["w"]))
        elif action == "shutdown":
            self._event("shutdown command")
            self._stop.set()
            with self._cond:
                self._cond.notify_all()

    # ------------------------------------------------------------------ client input
    def _on_sip(self, state) -> None:
        # the latency runs from the instant the serial read returned the SIP's last byte (the client's stamp)
        t_read = state.read_monotonic if state.read_monotonic is not None else time.monotonic()
        self._sip_arrived = self.robot.timer.now()  # monotonic (or virtual): the missed-SIP timer's start
        if self.settings.control_in_reader:
            if self._closed or self._stop.is_set():
                return
            try:
                with self._cycle_lock:
                    self._cycle(state, t_read)
            except Exception as exc:  # noqa: BLE001 - any failure must stop the robot
                self.error = exc
                log.exception("%s: control cycle failed; stopping the robot", self.name)
                self._stop.set()
                with self._cond:
                    self._cond.notify_all()
            return
        with self._cond:
            self._pending = state
            self._pending_wall = t_read
            self._cond.notify_all()

    def _on_link(self, link_state, reason: str) -> None:
        if link_state is LinkState.LOST:
            self._link_was_lost = True
            self._pause(f"link lost: {reason}", "stopped")
            self._set_state("link_lost", f"link lost: {reason}")
        elif link_state is LinkState.CONNECTED and self._link_was_lost:
            self.estimator.reset_odometry()
            self._set_state("stopped", "link back after a loss; waiting for a resume command")
        elif link_state is LinkState.CLOSED and not self._closed:
            self.core.stop(f"client closed: {reason}")
            self._set_state("stopped", f"client closed: {reason}")
        with self._cond:
            self._cond.notify_all()

    # ------------------------------------------------------------------ control thread
    def _control_main(self) -> None:
        missed_after = self.settings.missed_sip_after_s
        clock, timer = self.robot.clock, self.robot.timer  # stamps; timeouts (immune to wall-clock steps)
        try:
            while not self._stop.is_set():
                with self._cond:
                    if missed_after is None:
                        while self._pending is None and not self._stop.is_set():
                            self._cond.wait(0.5)
                    elif self._pending is None and not self._stop.is_set():
                        timer.wait(self._cond, missed_after)
                    sip, t_wall = self._pending, self._pending_wall
                    self._pending = None
                if sip is None:
                    if missed_after is not None and not self._stop.is_set() and self._last_sip is not None \
                            and self.robot.link_state is LinkState.CONNECTED:
                        with self._cycle_lock:      # decided under the lock: a SIP's cycle may just have run
                            if self._sip_missed(timer.now(), missed_after):
                                self._cycle(self._predicted(clock.now()), time.monotonic())
                    continue
                with self._cycle_lock:
                    self._cycle(sip, t_wall)
        except BaseException as exc:  # noqa: BLE001 - any failure must stop the robot
            self.error = exc
            log.exception("%s: control loop failed; stopping the robot", self.name)
        finally:
            self._shutdown("control loop ended" if self.error is None else f"control loop failed: {self.error!r}")

    def _sip_missed(self, now: float, missed_after: float) -> bool:
        """True when for ``missed_after`` s (of the timer clock, up to ``now``) no SIP arrived and no cycle ended:
        a cycle that took longer than that (a loaded machine, the start's first plan) leaves the next SIP
        waiting in the link, not lost, so the wait counts from the cycle's end (call with the cycle lock held)."""
        return now - max(self._sip_arrived, self._cycle_done) >= missed_after - 1e-9

    def cycle_without_sip(self, t: float) -> bool:
        """Run a cycle at time t (s) on the estimator's prediction, for a SIP that was destroyed on the link
        (the lock-step driver calls this; in real time the control thread does it by itself after
        ``missed_sip_after_s``). Keeps the commands flowing, so the client's command timeout does not stop the
        robot for a lost packet. False (and nothing happens) before the first SIP, when there is nothing to
        predict from."""
        with self._cond:
            if self._last_sip is None or self._closed:
                return False
            if self._pending is None:
                self._pending = self._predicted(t)
                self._pending_wall = time.monotonic()
                self._cond.notify_all()
            return True

    def _predicted(self, t: float) -> "_Predicted":
        last = self._last_sip
        return _Predicted(t, None, last.v, last.w)

    def _cycle(self, sip, t_read: float) -> None:
        """One control cycle on ``sip`` (a SIP's state or a prediction); ``t_read``: ``time.monotonic()`` (s) when
        the serial read returned the SIP's last byte, where the cycle's latency starts."""
        t = sip.t
        late_s = self._check_late()
        self._check_server(late_s)
        self._check_battery(sip)
        t_team = t + self.clock_offset.offset_s
        if sip.pose is not None:
            x_o, y_o, th_o = sip.pose
            self.estimator.add_odometry(t, x_o, y_o, th_o)
            if self.initial_pose is not None and not self.estimator.initialised:
                p = self.initial_pose
                self.estimator.initialise(p.x, p.y, p.theta, t)
            self._last_sip = sip
        else:
            self.missed_sips += 1
        est = self.estimator.estimate(t)
        own = Pose(est.x_m, est.y_m, est.theta_rad) if est is not None else None
        if isinstance(self.core, FollowerCore):
            if self.settings.lockstep_wait_s > 0 and self.core.t0 is not None:
                leaders = self.core.leaders_at(t_team - self.core.t0)
                self.team.wait_fresh(leaders, t_team, self.settings.lockstep_wait_s,
                                     on_time_s=1.5 * self.settings.dt)
            state = RobotState(own, sip.v, sip.w, est.cov) if own is not None else None   # weighed by its covariance
            d = self.core.decide(t_team, state, sip.v, sip.w, self.team, late_s)
            if d.latch:        # a leader's data went missing: held, the schedule paused, until a resume
                self._pause(d.reason, "holding")
        else:
            d = self.core.decide(t_team, sip.v, sip.w, self._mono())
        v, w = d.v, d.w
        if self.guard is not None and own is not None and (v or w):
            goal = (d.row["x_d"], d.row["y_d"]) if "x_d" in d.row else None
            v, w = self.guard.adjust(t_team, own, getattr(sip, "sonar", None), v, w, (self.nearby, self.team), goal)
            d = replace(d, v=v, w=w)       # the log and the recording keep the command sent
        if self.robot.link_state is LinkState.CONNECTED:
            self._send(v, w)
        latency = time.monotonic() - t_read
        self.latencies_s.append(latency)
        if own is not None:        # after the command: the team's news must not delay this robot's command
            self._publish_posture(t_team, est, sip, d.state)
        plan = self.core.plan() if d.state == "running" else None
        if plan is not None:
            self._publish_plan(plan)
        self._set_state(d.state, d.reason)
        self._report_preflight()
        row = self._log(t_team, own, sip, d, latency)
        if self.observer is not None:
            self.observer.cycle(self, t_team, sip, est, d, row)
        if self.settings.telemetry:
            self._publish_telemetry(t_team, {"control": telemetry_control(self.role, d.state, d.reason, sip.v, sip.w,
                                                                          v, w, row), "sip": telemetry_sip(sip)})
        self._cycle_done = self.robot.timer.now()
        with self._cond:
            self.cycles += 1
            self._cond.notify_all()

    def _send(self, v: float, w: float) -> None:
        """Send (v m/s, w rad/s). ARCOS takes whole mm/s and deg/s, so small turn rates would round to zero and
        leave a dead band in the heading loop; the rounding error is carried to the next command (first-order
        error feedback), so the commanded rates average to the wanted ones."""
        if v == 0.0 and w == 0.0:
            self._residual = (0.0, 0.0)
            self.robot.set_velocity(0.0, 0.0)
            return
        rv, rw = self._residual
        lim, own = self.robot.limits, self.core.limits
        v_req = _with_carry(v, rv, min(lim.v_max, own.v_max))
        w_req = _with_carry(w, rw, min(lim.w_max, own.w_max))
        v_sent, w_sent = self.robot.set_velocity(v_req, w_req)
        # carry only the rounding part, not what the limits clamped away
        self._residual = (_bounded(v_req - v_sent, 0.001), _bounded(w_req - w_sent, math.radians(1.0)))

    def _publish_posture(self, t: float, est, sip, state: str) -> None:
        self._seq += 1
        std = est.std
        body = posture_body(self.name, t, est.x_m, est.y_m, est.theta_rad, sip.v, sip.w,
                            "waiting" if state == "starting" else state, std, self._limits_body)
        if self.guard is not None:
            body["room"] = self.guard.room()
        try:
            self.bus.publish(Message("posture", self.name, self._seq, t, body))
        except MessageError as exc:
            log.warning("%s: posture not published: %s", self.name, exc)

    def _publish_telemetry(self, t: float, parts: dict) -> None:
        self._seq += 1
        body = {"robot": self.name, **{k: v for k, v in parts.items() if v is not None}}
        try:
            self.bus.publish(Message("telemetry", self.name, self._seq, t, body))
        except MessageError as exc:
            log.warning("%s: telemetry not published: %s", self.name, exc)

    def _publish_plan(self, plan) -> None:
        self._seq += 1
        body = plan_body(self.name, plan.t0, plan.dt, plan.v, plan.w, plan.known)
        try:
            self.bus.publish(Message("plan", self.name, self._seq, plan.t0, body))
        except MessageError as exc:
            log.warning("%s: plan not published: %s", self.name, exc)

    def _set_state(self, state: str, reason: str) -> None:
        """Keep and publish the state: on every change, and every ``report_period_s`` (so that a restarted
        server learns it); ``link_lost`` stays while the client's link is lost."""
        if state != "link_lost" and self.robot.link_state is LinkState.LOST:
            return      # a cycle on the lost link's last SIPs: the team hears link_lost until the link is back
        now = self._mono()
        if state == self.state and reason == self.reason and now - self._last_status < self.settings.report_period_s:
            return
        self._last_status = now
        changed = state != self.state
        self.state, self.reason = state, reason
        if changed:
            self._event(f"state {state}" + (f": {reason}" if reason else ""))
        body = {"robot": self.name, "state": state, "reason": reason[:500], "link": self.robot.link_state.value,
                "team_stop": self._team_stop}
        if self.paused_at is not None:
            body["paused_at"] = self.paused_at
        if isinstance(self.core, FollowerCore):     # a restarted server continues the team's switches from it
            body["schedule"] = schedule_entries(self.core.schedule)
        self._seq += 1
        try:
            self.bus.publish(Message("status", self.name, self._seq, self.team_now(), body))
        except MessageError as exc:  # pragma: no cover - the body is built here
            log.warning("%s: status not published: %s", self.name, exc)

    # ------------------------------------------------------------------ preflight and battery
    def _low_battery_v(self) -> float | None:
        """The robot's CONFIG low-battery level (V), None when the robot does not give one."""
        cfg = self.robot.config
        level = cfg.low_battery_v if cfg is not None else 0.0
        return level if level > 0 else None

    def preflight_problems(self) -> list[str]:
        """This agent's failed preflight checks (empty when it may start), each naming the machine, the robot
        and the fix."""
        where = f"{self.name} on {self.settings.machine}"
        out = []
        best = self.clock_offset.best()
        limit = self.settings.max_clock_offset_s
        if best is None:
            out.append(f"{where}: clock offset to the group server not measured yet: is the server running, on "
                       "the same bus?")
        elif abs(best.offset_s) - best.bound_s > limit:     # beyond the limit whatever the path's asymmetry
            out.append(f"{where}: clock {1e3 * best.offset_s:+.1f} ms off the server's (± {1e3 * best.bound_s:.1f} ms,"
                       f" limit {1e3 * limit:g} ms): synchronise the clocks with chrony (hardware.md)")
        elif best.bound_s > limit and self.clock_offset.samples < CLOCK_PATIENCE:
            out.append(f"{where}: clock offset to the server not known to {1e3 * limit:g} ms yet ("
                       f"{1e3 * best.offset_s:+.1f} ± {1e3 * best.bound_s:.1f} ms from the quickest exchange so far;"
                       f" measuring for up to {CLOCK_PATIENCE} exchanges): wait, or check the bus's latency")
        elif best.bound_s > limit and not self._offset_unsure:
            self._offset_unsure = True
            log.warning("%s: clock offset to the server %+.1f ± %.1f ms after %d exchanges: the bus is too slow to "
                        "check it to %g ms; trusting chrony", self.name, 1e3 * best.offset_s, 1e3 * best.bound_s,
                        self.clock_offset.samples, 1e3 * limit)
        hb = self.watch.last_body
        if hb and hb.get("config_hash") != self.settings.config_hash:
            out.append(f"{where}: configuration file differs from the group server's: copy the server's file to "
                       f"{self.settings.machine}")
        if hb and hb.get("code_version") != self.settings.code_version:
            out.append(f"{where}: code version {self.settings.code_version!r} differs from the server's "
                       f"{hb.get('code_version')!r}: install the same version on both machines")
        st, low = self.robot.state, self._low_battery_v()
        if st is None:
            out.append(f"{where}: no data from the robot yet: check its cable and power")
        elif low is not None and st.battery <= low:
            out.append(f"{where}: battery {st.battery:.1f} V, at or under the robot's low-battery level {low:.1f} V: "
                       "charge or swap the battery")
        return out

    def _report_preflight(self) -> None:
        """Publish the preflight report when it changed, and every ``report_period_s`` (while running, checked
        only then: the cycle's time is the robot's)."""
        now = self._mono()
        running = self.core.t0 is not None and self.paused_at is None
        if running and now - self._last_report < self.settings.report_period_s:
            return
        problems = self.preflight_problems()
        if problems == self._report_problems and now - self._last_report < self.settings.report_period_s:
            return
        self._warn_preflight(problems, now)
        self._last_report, self._report_problems = now, problems
        best, st, low = self.clock_offset.best(), self.robot.state, self._low_battery_v()
        body = {"robot": self.name, "machine": self.settings.machine[:255], "ok": not problems,
                "problems": [p[:500] for p in problems[:32]], "config_hash": self.settings.config_hash,
                "code_version": self.settings.code_version}
        if best is not None:
            body.update(clock_offset_s=best.offset_s, clock_delay_s=best.delay_s, clock_bound_s=best.bound_s)
        if st is not None:
            body["battery_v"] = st.battery
        if low is not None:
            body["low_battery_v"] = low
        self._seq += 1
        try:
            self.bus.publish(Message("preflight", self.name, self._seq, self.team_now(), body))
        except MessageError as exc:
            log.warning("%s: preflight report not published: %s", self.name, exc)

    def _warn_preflight(self, problems: list[str], now: float) -> None:
        """Log failed checks once per change; the first seconds' "not yet" (no heartbeat, no SIP yet: the
        server and the robot were just started too) only when they last past ``PREFLIGHT_GRACE_S``."""
        if not problems or problems == self._warned_problems:
            return
        waiting = all(any(mark in p for mark in PREFLIGHT_WAITING) for p in problems)
        if waiting and now - self._created_mono < PREFLIGHT_GRACE_S:
            return
        self._warned_problems = problems
        log.warning("%s: preflight: %s", self.name, "; ".join(problems))

    def _check_battery(self, sip) -> None:
        """During the run: a battery under the low-battery level for ``battery_low_for_s`` stops the team."""
        battery, low = getattr(sip, "battery", None), self._low_battery_v()
        if battery is None or low is None or self.core.t0 is None or battery > low:
            self._battery_low_since = None
            return
        now = self._mono()
        if self._battery_low_since is None:
            self._battery_low_since = now
        elif now - self._battery_low_since >= self.settings.battery_low_for_s and not self._team_stop:
            self._team_stop = True
            self._pause(f"battery {battery:.1f} V under the robot's low-battery level {low:.1f} V on "
                        f"{self.settings.machine}: charge or swap the battery", "stopped")

    def _event(self, text: str) -> None:
        t = self.team_now()
        self.events.append((t, text))
        log.info("%s at %.2f s: %s", self.name, t, text)
        if self.observer is not None:
            self.observer.event(self, t, text)

    def _log(self, t: float, own: Pose | None, sip, d: Decision, latency: float) -> dict | None:
        """Write the cycle's run-log row (when there is a log) and return it; None before the start."""
        if self.runlog is None and self.observer is None and not self.settings.telemetry:
            return None
        t0 = self.core.t0
        if t0 is not None and self.paused_at is not None:
            t = t0 + self.paused_at          # schedule time stands still while paused: the log stays in order
        row = {"t": t - t0 if t0 is not None else t - 1e6, "robot": self.name, "role": self.role, "state": d.state,
               "v": sip.v, "w": sip.w, "v_cmd": d.v, "w_cmd": d.w, "latency_s": latency, "reason": d.reason}
        if t0 is None:
            return None  # nothing to plot before the start; the events record it
        if own is not None:
            row.update(x=own.x, y=own.y, theta=own.theta)
        if self.truth is not None:
            xt, yt, tht = self.truth()
            row.update(x_true=xt, y_true=yt, theta_true=tht)
        row.update(d.row)
        if self.runlog is not None:
            self.runlog.write(row)
        return row

    # ------------------------------------------------------------------ lifecycle
    def drain_outbox(self, timeout_s: float) -> bool:
        """Wait (wall time) until every message the agent queued has gone to the bus (the lock-step driver
        does, so that the server's next step sees this cycle's postures and states)."""
        return self.bus.outbox.drain(timeout_s) if isinstance(self.bus, QueuedPublisher) else True

    def wait_cycles(self, n: int, timeout_s: float) -> bool:
        """Block (wall time) until the agent has completed ``n`` cycles in total."""
        with self._cond:
            return self._cond.wait_for(lambda: self.cycles >= n or self._closed, timeout_s)

    def _shutdown(self, reason: str) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.core.stop(reason)
            if self.guard is not None:
                self.guard.close()
            self.state, self.reason = "exited", reason
            self._seq += 1
            self.bus.publish(Message("status", self.name, self._seq, self.team_now(),
                                     {"robot": self.name, "state": "exited", "reason": reason[:500]}))
        except Exception:  # noqa: BLE001 - the bus may already be closed
            log.debug("%s: could not announce the exit", self.name, exc_info=True)
        finally:
            self.robot.close()
            if isinstance(self.bus, QueuedPublisher):      # the exit announcement goes out, if the bus can
                self.bus.close_outbox(1.0)
            self._keep_calibration()
        with self._cond:
            self._cond.notify_all()

    def _keep_calibration(self) -> None:
        """Save what the estimator learned of this robot (after the robot is stopped; never raises)."""
        if self.calibration is None:
            return
        try:
            record = self.calibration.save(self.estimator.calibration())
        except (CalibrationStoreError, OSError, ValueError) as exc:
            log.error("%s: calibration not kept: %s", self.name, exc)
            return
        if record is not None:
            log.info("%s: calibration kept for serial %s (distance scale %.4f, turn scale %.4f)", self.name,
                     record.serial, record.dist_conv_factor / self.calibration.dist_conv_factor, record.turn_scale)

    def close(self, reason: str = "agent closed") -> None:
        """Stop the control loop and the robot (idempotent)."""
        self._stop.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(5.0)
        self._shutdown(reason)

    @property
    def closed(self) -> bool:
        return self._closed


def _bounded(x: float, limit: float) -> float:
    return min(max(x, -limit), limit)


def _with_carry(x: float, carry: float, limit: float) -> float:
    """x plus the carried rounding error, which never takes a command inside the robot's limit beyond it (a
    command already beyond it goes as it is: the client clamps it and says so)."""
    return x + carry if abs(x) > limit else _bounded(x + carry, limit)


def make_core(name: str, schedule, gains: str, leader_program: LeaderProgram | None, limits: Limits = P3DX_LIMITS,
              bearing: BearingFrame | str = BearingFrame.LEADER, dt: float = 0.1,
              end_s: float | None = None, error_noise: tuple[float, float] | None = None,
              teleop_timeout_s: float = 0.5, resume_ramp_s: float = 1.0) -> FollowerCore | LeaderCore:
    """The core for ``name``: a LeaderCore for the schedule's group leader, else a FollowerCore."""
    if name == schedule.group_leader:
        return LeaderCore(name, leader_program, limits, dt, teleop_timeout_s=teleop_timeout_s, end_s=end_s,
                          resume_ramp_s=resume_ramp_s)
    return FollowerCore(name, schedule, gains, limits, bearing, dt, error_noise)


__all__ = ["AgentSettings", "RobotAgent", "make_core"]
