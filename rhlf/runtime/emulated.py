"""A whole team on the built-in emulator: robots on emulated serial links, camera, bus, agents, group server.

:class:`EmulatedTeam` builds, from a :class:`~rhlf.formation.scenario.Scenario`, an :class:`aria_link.emulator.Emulator`
with one robot per scenario robot at its initial pose (the group leader an AmigoBot, the followers P3-DX
unless told otherwise), each on its own in-process serial endpoint ``emu://...`` reached through pyserial
and the real ARCOS protocol by an :class:`aria_link.client.robot.Robot`; the emulated ceiling camera on the
world's true poses (or, with ``CameraSettings(kind="vision")``, synthetic ceiling cameras whose rendered images
go through the marker detector, :mod:`rhlf.runtime.vision_camera`); an in-process team bus; one :class:`~rhlf.runtime.agent.RobotAgent` per robot and the
:class:`~rhlf.runtime.server.GroupServer`.

Virtual time in lock-step (:meth:`EmulatedTeam.run`): per SIP cycle the server steps (camera fixes, formation,
start, team snapshot), the emulator advances exactly one SIP cycle (every robot sends one SIP), and the driver
waits until every agent has handled its SIP and written its command (which the emulator applies at the same
virtual time). A SIP destroyed by a link fault is recognised (the client has read every byte the robot sent
and made no SIP of them) and the agent runs that cycle on its estimator's prediction instead, as it would
in real time after a missed SIP. The outcome does not depend on thread timing, and the run goes as fast as
the computer allows.
"""
from __future__ import annotations

import itertools
import logging
import math
import threading
import time
from dataclasses import dataclass, field, replace
from typing import Callable, Mapping

from aria_link.clock import VirtualClock
from aria_link.client.robot import Robot
from aria_link.emulator import Emulator

from rhlf.control.law import Limits
from rhlf.control.geometry import BearingFrame
from rhlf.formation.leader import LeaderProgram
from rhlf.formation.narrow import NarrowWatch
from rhlf.formation.scenario import Scenario

from .agent import AgentSettings, RobotAgent, make_core
from .assembly import camera_poll, emulated_camera, emulated_robots
from .bus import InProcessBus, InProcessHub, TeamBus
from .bus_keys import EVERYTHING
from .calibration_store import CalibrationSettings
from .guard import NEIGHBOUR_RADIUS_M
from .limits import robot_limits
from .runlog import RunLog
from .server import GroupServer
from .signals import signal_of, signals_deferred

log = logging.getLogger(__name__)

_instance = itertools.count(1)
#: Noise (σ m, σ rad) of the tracking error measured from camera-corrected estimates of the emulated camera
#: (σ_e ≈ √(2σ_p² + l²σ_h²), σ_θ ≈ √2·σ_h with σ_p ≈ 5 mm, σ_h ≈ 0.6°, l = 1 m).
FAST_ERROR_NOISE = (0.01, 0.015)
#: Virtual time (s) by which every emulated robot has connected; the run starts from there.
SETTLE_S = 2.0


@dataclass
class CameraSettings:
    """The ceiling camera (Hz, s, m, rad): ``kind`` ``emulated`` (the true poses with seeded noise, delivered
    through the group server) or ``vision`` (synthetic images through the detector, fixes from the cameras on
    the team bus: :mod:`rhlf.runtime.vision_camera`; the noise settings do not apply)."""

    kind: str = "emulated"
    frame_rate_hz: float = 5.0
    image_size: tuple[int, int] = (1280, 720)
    """``vision`` only: the synthetic cameras' frames (pixels)."""
    latency_s: float = 0.2
    noise_std_m: float = 0.005
    noise_std_rad: float = math.radians(0.5)
    outlier_fraction: float = 0.0
    seed: int = 1
    record_frames_hz: float = 0.0
    """``vision`` only: also record the cameras' frames, this many per second per camera (JPEG, in the team's
    recording: :mod:`rhlf.recording.frames`); 0: none."""


@dataclass
class TeamSettings:
    """Everything an emulated run needs besides the scenario."""

    gains: str = "paper"
    bearing: BearingFrame | None = None
    profiles: Mapping[str, str] = field(default_factory=dict)
    """Robot name -> profile (default: the scenario's, else amigo-sh for the group leader, p3dx-sh for the followers)."""
    faults: Mapping[str, str] = field(default_factory=dict)
    """Robot name -> emulator fault spec for its link (e.g. ``corrupt=0.01``)."""
    seed: int = 1
    camera: CameraSettings = field(default_factory=CameraSettings)
    stale_after_s: float = 0.5
    lost_after_s: float = 2.0
    leader_program: LeaderProgram | None = None
    """Default: the scenario's program."""
    limits: Limits | None = None
    """Every robot's limits; None (default): each robot's own, from its profile and CONFIG
    (:func:`rhlf.runtime.limits.robot_limits`)."""
    lockstep_wait_s: float = 0.5
    error_noise: tuple[float, float] | None = FAST_ERROR_NOISE
    """`fast` mode only: noise of the measured tracking error (σ m, σ rad) for the noise-aware design; None:
    the plain design. The default matches the emulated camera through the estimators."""
    calibration: Mapping[str, CalibrationSettings] | None = None
    """Robot name -> where its calibration is kept (each emulated robot's serial number is ``EMU-<name>``);
    None: the plain estimator."""
    teleop: bool = False
    """The group leader is teleoperated (a stream of :meth:`GroupServer.teleop` samples) instead of programmed."""
    server_timeout_s: float = 0.5
    command_window_s: float = 1.0
    max_clock_offset_s: float = 0.01
    resume_ramp_s: float = 1.0
    avoidance: bool | None = None
    """Every agent runs the safety layer on its sonar (:mod:`rhlf.runtime.guard`); None: when the scenario has walls."""
    telemetry: bool = True
    """Each agent publishes its ``telemetry`` for observers (:class:`~rhlf.runtime.agent.AgentSettings`)."""


@dataclass
class RunOutcome:
    """What happened: schedule duration reached (s of schedule time), wall time (s), events and stops."""

    t_end: float
    wall_s: float
    interrupted: bool = False
    events: list[tuple[float, str, str]] = field(default_factory=list)
    """(schedule time s, negative before the start; robot or ``*``; text) from the server and every agent."""
    lost: list[str] = field(default_factory=list)
    signal: int | None = None
    """The signal that interrupted the run (Ctrl-C is SIGINT), None when it was not interrupted by one."""


def narrow_watch(scenario: Scenario) -> NarrowWatch | None:
    """The group server's narrow-passage switch of the scenario, None when it has none."""
    if scenario.narrow is None:
        return None
    return NarrowWatch(scenario.narrow, scenario.schedule, scenario.formations[scenario.narrow.formation])


class EmulatedTeam:
    """A scenario's team on the emulator (see the module docstring). Use as a context manager."""

    def __init__(self, scenario: Scenario, settings: TeamSettings | None = None, runlog: RunLog | None = None,
                 bus_factory: Callable[[str], TeamBus] | None = None, server_id: str = "server",
                 recording=None) -> None:
        """
        :param recording: a :class:`rhlf.recording.RunRecording` (every agent's cycles, the links' bytes, the
            server's bus traffic, on the virtual clock), or None.
        :param bus_factory: makes the bus endpoint of the server (called with ``server_id``) and of each robot
            (called with its name); default: endpoints on one :class:`InProcessHub` (:attr:`hub`).
        """
        self.scenario = scenario
        self.settings = s = settings or TeamSettings()
        self.runlog = runlog
        self.clock = VirtualClock()
        self.recording = recording
        if recording is not None:
            recording.now = self.clock.now
        prefix = f"rhlf{next(_instance)}-{id(self):x}-"
        specs = emulated_robots(scenario, list(scenario.robots), s.profiles, s.faults)
        self.emulator = Emulator(specs, "inproc", clock=self.clock, seed=s.seed, inproc_prefix=prefix,
                                 walls=scenario.walls)
        if s.camera.kind not in ("emulated", "vision"):
            raise ValueError(f"camera kind must be 'emulated' or 'vision', got {s.camera.kind!r}")
        c = s.camera
        self.camera = emulated_camera(self.emulator.true_poses, self.clock.now, c.frame_rate_hz, c.latency_s,
                                      c.noise_std_m, c.noise_std_rad, c.seed, c.outlier_fraction)
        self.hub = InProcessHub()
        self._bus = bus_factory or (lambda _name: InProcessBus(self.hub))
        self.buses: list[TeamBus] = []
        self.vision = None
        if s.camera.kind == "vision":
            from .camera_station import FixPublisher
            from .vision_camera import VisionCameras
            profiles = {name: spec.profile for name, spec in zip(scenario.robots, specs)}
            self.vision = VisionCameras(scenario, profiles, FixPublisher(self._new_bus, team_clock=self.clock.now),
                                        self.emulator.true_poses, self.emulator.true_velocities,
                                        s.camera.frame_rate_hz, s.camera.latency_s, s.camera.seed,
                                        s.camera.image_size)
            if recording is not None and s.camera.record_frames_hz > 0:
                self.vision.on_image = recording.frame_tap(s.camera.record_frames_hz).offer
        self.server_id = server_id
        self.server_alive = True
        self.server = self._new_server()
        self.robots: dict[str, Robot] = {}
        self.agents: dict[str, RobotAgent] = {}
        self.lost_sips: dict[str, int] = {}
        """SIPs destroyed on each robot's link (recognised by the lock-step)."""
        try:
            self._connect()
        except BaseException:       # a failure or a signal half-way: stop and close what was opened
            self.close()
            raise

    # ------------------------------------------------------------------ set-up
    def _new_server(self, epoch: str | None = None) -> GroupServer:
        bus = self._new_bus(self.server_id)
        server = GroupServer(self.server_id, bus, self.scenario.schedule, self.clock.now,
                             lost_after_s=self.settings.lost_after_s,
                             camera_poll=camera_poll(self.camera) if self.vision is None else None,
                             start_delay_s=self.scenario.dt, epoch=epoch, camera_required=True,
                             camera_ids=self.vision.ids if self.vision is not None else (),
                             narrow=narrow_watch(self.scenario),
                             neighbour_radius_m=NEIGHBOUR_RADIUS_M if self._guarded() else None)
        if self.recording is not None:      # the recording keeps every message of the team, the server's own too
            bus.set_interest(EVERYTHING)
            bus.subscribe(None, self.recording.on_bus)
        return server

    def _guarded(self) -> bool:
        """Whether the agents run the safety layer."""
        a = self.settings.avoidance
        return a if a is not None else bool(self.scenario.walls)

    def kill_server(self) -> None:
        """Fault: the group server dies (as by SIGKILL): no more heartbeats, fixes or commands."""
        self.server_alive = False
        self.server.bus.close()

    def restart_server(self, epoch: str | None = None) -> GroupServer:
        """A new group server process in place of the dead one: a new epoch, nothing remembered."""
        if self.server_alive:
            self.kill_server()
        self.server = self._new_server(epoch)
        self.server_alive = True
        return self.server

    def _new_bus(self, name: str) -> TeamBus:
        bus = self._bus(name)
        self.buses.append(bus)
        return bus

    def _connect(self) -> None:
        """Open every robot's client while the virtual clock moves (the handshake needs the robot's replies)."""
        emu = self.emulator
        urls = emu.urls
        done = emu.call_advancing({name: (lambda u=url, n=name: Robot.connect(
            u, clock=self.clock, name=n, handle_signals=False, profile=self.settings.profiles.get(n),
            capture=self.recording.link(n) if self.recording is not None else None))
            for name, url in urls.items()}, step_s=0.01, timeout_s=30.0)
        self.robots.update(done.results)
        if done.unfinished:
            raise TimeoutError("emulated robots did not finish the handshake within 30 s")
        if done.errors:
            self.close()
            name, exc = next(iter(done.errors.items()))
            raise RuntimeError(f"could not connect to emulated robot {name}: {exc}") from exc
        # The handshakes end at thread-timing-dependent virtual times: go on to a fixed instant so that what
        # follows (camera frames, start, control) does not depend on them.
        settle = max(SETTLE_S, math.ceil(self.clock.now() + 0.5))
        while self.clock.now() < settle - 1e-9:
            before = {n: r.stats.sips for n, r in self.robots.items()}
            emu.advance_to_next_sip(until=settle)
            deadline = time.monotonic() + 2.0
            for n, r in self.robots.items():
                while r.stats.sips == before[n] and r.stats.bytes_handled < emu[n].bytes_to_client \
                        and time.monotonic() < deadline:
                    time.sleep(0.0002)
        s = self.settings
        settings = AgentSettings(stale_after_s=s.stale_after_s, dt=self.scenario.dt, server_id=self.server.id,
                                 camera_ids=self.vision.ids if self.vision is not None else (),
                                 lockstep_wait_s=s.lockstep_wait_s, missed_sip_after_s=None,
                                 server_timeout_s=s.server_timeout_s, command_window_s=s.command_window_s,
                                 max_clock_offset_s=s.max_clock_offset_s,
                                 avoidance=self._guarded(),
                                 telemetry=s.telemetry)
        program = None if s.teleop else s.leader_program if s.leader_program is not None else self.scenario.leader
        for name in self.scenario.robots:
            robot = self.robots[name]
            limits = s.limits if s.limits is not None else robot_limits(robot.profile, robot.config)
            core = make_core(name, self.scenario.schedule, s.gains, program, limits,
                             s.bearing or self.scenario.bearing, self.scenario.dt, end_s=self.scenario.duration,
                             error_noise=s.error_noise, resume_ramp_s=s.resume_ramp_s)
            truth = (lambda n=name: self.emulator[n].true_pose)
            cal = s.calibration.get(name) if s.calibration is not None else None
            self.agents[name] = RobotAgent(name, self.robots[name], self._new_bus(name), core,
                                           replace(settings, calibration=cal), self.runlog, truth,
                                           observer=self.recording)

    # ------------------------------------------------------------------ lock-step
    def _sip_lost(self, name: str, expected_bytes: int, sips_before: int) -> bool:
        """True when robot ``name``'s client has handled every byte sent so far and made no new SIP of them (so
        the SIP was destroyed on the link)."""
        st = self.robots[name].stats
        return st.bytes_handled >= expected_bytes and st.sips == sips_before

    def step(self) -> float:
        """One lock-step SIP cycle; returns the team time after it (s)."""
        if self.vision is not None:
            self.vision.step(self.clock.now())
        if self.server_alive:
            self.server.step()
        marks = {n: a.cycles for n, a in self.agents.items()}
        sips = {n: r.stats.sips for n, r in self.robots.items()}
        t = self.emulator.advance_to_next_sip()   # ends exactly on a SIP instant: clients read it at that time
        waiting = {n for n, a in self.agents.items() if not a.closed and self.emulator[n].plugged}
        expected = {n: self.emulator[n].bytes_to_client for n in waiting}
        deadline = time.monotonic() + 5.0
        marks_lost: set[str] = set()
        while waiting:
            for n in list(waiting):
                a = self.agents[n]
                if a.cycles > marks[n] or a.closed:
                    waiting.discard(n)
                elif n not in marks_lost and self._sip_lost(n, expected[n], sips[n]):
                    # every byte handled and still no SIP: it was destroyed; the agent runs on its prediction
                    self.lost_sips[n] = self.lost_sips.get(n, 0) + 1
                    marks_lost.add(n)
                    if not a.cycle_without_sip(t):
                        waiting.discard(n)
            if waiting:
                if time.monotonic() > deadline:
                    log.warning("lock-step: no reply from %s within 5 s at t=%.1f s", sorted(waiting), t)
                    break
                n = next(iter(waiting))
                self.agents[n].wait_cycles(marks[n] + 1, 0.0005)
        for n, a in self.agents.items():     # this cycle's postures and states are on the bus before the next
            if not a.drain_outbox(5.0):
                log.warning("lock-step: %s's messages not on the bus within 5 s at t=%.1f s", n, t)
        return t

    def run(self, duration_s: float | None = None, progress: Callable[[float, float], None] | None = None,
            stop: threading.Event | None = None, max_start_s: float = 10.0) -> RunOutcome:
        """Run in lock-step until ``duration_s`` of schedule time (default the scenario's) has passed.

        ``progress(t_schedule, duration)`` is called after every cycle; ``stop`` ends early, and so does Ctrl-C
        (KeyboardInterrupt, also from ``progress``) or another signal of
        :func:`~rhlf.runtime.signals.stop_signals`: the outcome then says ``interrupted`` and which ``signal``.
        """
        duration = self.scenario.duration if duration_s is None else duration_s
        wall0 = time.perf_counter()
        t = self.clock.now()
        give_up = t + max_start_s
        interrupted, signum = False, None
        try:
            while True:
                if stop is not None and stop.is_set():
                    interrupted = True
                    break
                t = self.step()
                t0 = self.server.t0
                if t0 is None:
                    if t > give_up:
                        raise RuntimeError(f"the team did not start within {max_start_s} s: robots without a "
                                           f"posture: {self.server.waiting_for()}; preflight: "
                                           f"{'; '.join(self.server.preflight_problems()) or 'passed'}")
                    continue
                ts = t - t0
                if progress is not None:
                    progress(ts, duration)
                if ts >= duration - 1e-9:
                    break
        except KeyboardInterrupt as exc:
            interrupted, signum = True, signal_of(exc)   # Ctrl-C, SIGTERM...: stop here, keep the log, report it
        outcome = RunOutcome(t_end=(t - self.server.t0) if self.server.t0 is not None else 0.0,
                             wall_s=time.perf_counter() - wall0, interrupted=interrupted, signal=signum)
        t0 = self.server.t0 or 0.0
        outcome.events = sorted([(te - t0, n, text) for te, n, text in self.server.lost_events]
                                + [(te - t0, n, text) for n, a in self.agents.items() for te, text in a.events])
        outcome.lost = sorted({r for _, r, what in self.server.lost_events if what.startswith("lost")})
        return outcome

    # ------------------------------------------------------------------ teardown
    def close(self) -> None:
        """Close every agent (stopping its robot), then the emulator (a signal meanwhile waits for the end)."""
        with signals_deferred():
            for a in self.agents.values():
                a.close("run finished")
            for r in self.robots.values():
                r.close()
            self.emulator.close()
            for b in self.buses:
                b.close()

    def __enter__(self) -> "EmulatedTeam":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def unplug(team: EmulatedTeam, robot: str) -> None:
    """Fault for tests and demos: pull robot's serial cable (the emulated port disappears)."""
    team.emulator.unplug(robot)


def replug(team: EmulatedTeam, robot: str) -> None:
    """Plug robot's serial cable back in (its client reconnects by itself; the robot stays stopped until the
    server's ``resume``)."""
    team.emulator.replug(robot)


__all__ = ["CameraSettings", "EmulatedTeam", "RunOutcome", "TeamSettings", "replug", "unplug"]
