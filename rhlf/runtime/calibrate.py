"""``rhlf calibrate ROBOT``: drive one robot through a short calibration pattern under the camera and keep what
the self-calibrating estimator learned (odometry scales, marker offset, camera latency), as an operator does once
per robot.

Camera sources: ``udp`` (the image workstation's datagrams), ``vision`` (the camera workstations' fixes on the
team bus, each camera with its own latency) and, for ``emu://`` robots, ``emulated``.

The pattern (:func:`calibration_pattern`): a pause, then ``repeats`` times a straight forward, a full turn in
place to the left, a straight back to the start and a full turn in place to the right, with pauses between (the
straights give the distance and differential scales, the turns the turn scale and, as the marker circles the
axle, its offset; motion at all the latency). The robot needs ``distance_m`` of clear floor ahead, under the
camera.

Safety as in a run: on every way out (the end, Ctrl-C, SIGTERM, a lost link, an error) the robot gets zero
velocity and its client is closed (motors off, CLOSE). A session with too few applied camera fixes keeps
nothing.
"""
from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, TextIO

from aria_link.client.robot import Robot

from rhlf.estimation.calibration import Calibration
from rhlf.estimation.calibration_record import RobotRecord
from rhlf.estimation.config import EstimatorConfig
from rhlf.estimation.estimator import PoseEstimator

from .calibration_store import CalibrationSession, CalibrationSettings
from .config import LabConfig
from .signals import signals_deferred, stop_signals

log = logging.getLogger(__name__)

__all__ = ["CalibrationOutcome", "PatternSettings", "calibrate_robot", "calibration_pattern", "drive_pattern"]

#: (v m/s, ω rad/s, duration s)
Leg = tuple[float, float, float]


@dataclass(frozen=True)
class PatternSettings:
    """The calibration pattern (SI units)."""

    distance_m: float = 1.5
    speed_mps: float = 0.2
    turn_rate_rps: float = 0.5
    repeats: int = 3
    pause_s: float = 1.0
    min_fixes: int = 50
    """Applied camera fixes below which nothing is kept."""

    def __post_init__(self) -> None:
        for name in ("distance_m", "speed_mps", "turn_rate_rps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        if not (math.isfinite(self.pause_s) and self.pause_s >= 0):
            raise ValueError(f"pause_s must be a finite number >= 0, got {self.pause_s!r}")
        if self.repeats < 1:
            raise ValueError(f"repeats must be >= 1, got {self.repeats!r}")


def calibration_pattern(s: PatternSettings) -> tuple[Leg, ...]:
    """The legs of the pattern (see the module docstring)."""
    straight, turn, p = s.distance_m / s.speed_mps, 2.0 * math.pi / s.turn_rate_rps, s.pause_s
    legs: list[Leg] = [(0.0, 0.0, max(p, 1.0))]
    for _ in range(s.repeats):
        legs += [(s.speed_mps, 0.0, straight), (0.0, 0.0, p), (0.0, s.turn_rate_rps, turn), (0.0, 0.0, p),
                 (-s.speed_mps, 0.0, straight), (0.0, 0.0, p), (0.0, -s.turn_rate_rps, turn), (0.0, 0.0, p)]
    return tuple(legs)


def _command(legs: tuple[Leg, ...], t: float) -> tuple[float, float] | None:
    for v, w, d in legs:
        if t < d:
            return v, w
        t -= d
    return None


@dataclass
class CalibrationOutcome:
    """What a calibration session learned and kept."""

    calibration: Calibration | None
    record: RobotRecord | None
    fixes_applied: int
    fixes_rejected: int
    duration_s: float
    kept: bool
    reason: str = ""
    path: Path | None = None
    """The robot's record (None when nothing was kept)."""


def _vision_fixes(cfg: LabConfig, name: str, estimator: PoseEstimator, bus=None) -> Callable[[], None]:
    """Feed ``name``'s fixes from the camera workstations on the team bus (each with its own latency state) to
    ``estimator``; returns the closer of the bus endpoint."""
    from .lab import bus_factory
    from .messages import authorised, fix_args

    bus = bus if bus is not None else bus_factory(cfg)(name)
    cal = estimator.config

    def on_fix(msg) -> None:
        b = msg.body
        if b["robot"] == name and msg.sender in cfg.camera.ids and authorised(msg, cfg.server_id, cfg.camera.ids) is None:
            estimator.add_fix(*fix_args(b, cal.fix_std_m, cal.fix_std_rad), camera=msg.sender)

    bus.set_interest((f"robot/{name}/fix/*",))        # this robot's fixes only (rhlf.runtime.bus_keys)
    bus.subscribe("fix", on_fix)
    return bus.close


def drive_pattern(robot, estimator: PoseEstimator, legs: tuple[Leg, ...], step: Callable[[], object],
                  poll_fixes: Callable[[float], None] | None = None, stop: threading.Event | None = None) -> float:
    """Drive ``legs`` with ``robot`` while ``estimator`` follows its odometry (the caller feeds camera fixes,
    through ``poll_fixes(now)`` after each SIP or from its own thread). ``step()`` returns once the next SIP
    has been read (it raises if none comes: a lost link ends the pattern). Commands zero velocity at the end;
    the caller closes the robot. Returns the pattern time driven (s)."""
    def on_sip(state) -> None:
        if state.pose is not None:
            estimator.add_odometry(state.t, *state.pose)

    robot.add_listener(on_sip)
    try:
        robot.enable_motors()
        state = robot.state or robot.wait_for_sip(2.0)
        t0, t = state.t, 0.0
        while stop is None or not stop.is_set():
            cmd = _command(legs, t)
            if cmd is None:
                break
            robot.set_velocity(*cmd)
            step()
            t = robot.state.t - t0
            if poll_fixes is not None:
                poll_fixes(robot.clock.now())
        return t
    finally:
        with signals_deferred():
            robot.remove_listener(on_sip)
            robot.stop()


class _LockStep:
    """One SIP cycle of an in-process emulator on the virtual clock: the robot's commands received, the world
    advanced to the next SIP, that SIP read by the client."""

    def __init__(self, emulator, port: str, robot) -> None:
        self.emulator, self.port, self.robot = emulator, port, robot

    def __call__(self) -> None:
        emu, er, robot = self.emulator, self.emulator[self.port], self.robot
        _wait(lambda: er.bytes_from_client >= robot.stats.bytes_out, "the emulator did not get the command")
        sips = robot.stats.sips
        emu.advance_to_next_sip()
        _wait(lambda: robot.stats.sips > sips, "no SIP from the emulated robot")


def _wait(cond: Callable[[], bool], what: str, timeout_s: float = 5.0) -> None:
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            raise TimeoutError(f"lock-step: {what} within {timeout_s:g} s")
        time.sleep(0.0002)


def calibrate_robot(cfg: LabConfig, name: str, pattern: PatternSettings = PatternSettings(),
                    calibration_dir: str | Path | None = None, stream: TextIO | None = None,
                    stop: threading.Event | None = None, emulator=None) -> CalibrationOutcome:
    """Calibrate robot ``name`` of ``cfg`` under its camera (see the module docstring).

    ``emulator``: for an ``emu://`` robot, an in-process emulator that has it (its clock is used; the caller
    closes it), instead of the one built from the configuration; ``stop`` ends the pattern early (nothing is
    kept)."""
    if name not in cfg.robots:
        raise ValueError(f"robot {name!r} is not in the configuration (robots: {', '.join(cfg.robots)})")
    if cfg.camera.source == "none":
        raise ValueError("calibration needs the camera: camera.source is 'none'")
    rc = cfg.robots[name]
    settings = cfg.calibration[name] if cfg.calibration is not None else CalibrationSettings(
        Path(cfg.source).parent / "calibration" if cfg.source else Path("calibration"))
    if calibration_dir is not None:
        settings = CalibrationSettings(Path(calibration_dir), settings.marker_offset_m, settings.cameras)
    legs = calibration_pattern(pattern)
    total = sum(d for _, _, d in legs)
    if stream is not None:
        stream.write(f"rhlf calibrate: {name} on {rc.port}: {total:.0f} s pattern, straights of "
                     f"{pattern.distance_m:g} m both ways and full turns in place both ways; keep "
                     f"{pattern.distance_m + 0.5:g} m clear ahead, under the camera\n")
    with stop_signals():
        return _calibrate(cfg, name, legs, settings, pattern.min_fixes, stop, emulator)


def _calibrate(cfg: LabConfig, name: str, legs: tuple[Leg, ...], settings: CalibrationSettings, min_fixes: int,
               stop: threading.Event | None, emulator) -> CalibrationOutcome:
    rc = cfg.robots[name]
    total = sum(d for _, _, d in legs)
    own_emulator = emulator is None
    robot = camera_close = None
    t0 = time.perf_counter()
    try:
        if own_emulator:
            clock, emulator = _clock_and_emulator(cfg, name)
        else:
            clock = emulator.clock
        url = emulator.urls[rc.port[len("emu://"):]] if emulator is not None else rc.port
        virtual = emulator is not None and clock.is_virtual
        if virtual:
            box = emulator.call_advancing({name: lambda: Robot.connect(url, profile=rc.profile, clock=clock,
                                                                         name=name, handle_signals=False)})
            if name in box.errors or name not in box.results:
                raise box.errors.get(name) or TimeoutError(f"{name}: the handshake did not finish")
            robot = box.results[name]
        else:
            robot = Robot.connect(rc.port if emulator is None else url, baud=rc.baud, profile=rc.profile,
                                  clock=clock, name=name, handle_signals=False)
        session = CalibrationSession(settings, robot, EstimatorConfig())
        estimator = PoseEstimator(session.estimator_config)
        poll, camera_close = _camera(cfg, name, estimator, emulator, clock)
        step = _LockStep(emulator, rc.port[len("emu://"):], robot) if virtual else lambda: robot.wait_for_sip(1.0)
        driven = drive_pattern(robot, estimator, legs, step, poll, stop)
        robot.close()
        s = estimator.stats()
        cal = estimator.calibration()
        if driven < total - 0.5:
            return CalibrationOutcome(cal, None, s.fixes_applied, s.fixes_rejected, driven, False,
                                      f"pattern interrupted after {driven:.0f} of {total:.0f} s: nothing kept")
        if s.fixes_applied < min_fixes:
            return CalibrationOutcome(cal, None, s.fixes_applied, s.fixes_rejected, driven, False,
                                      f"only {s.fixes_applied} camera fixes of {name} applied (at least "
                                      f"{min_fixes} needed): is it under the camera? nothing kept")
        record = session.save(cal)
        if record is None:
            return CalibrationOutcome(cal, None, s.fixes_applied, s.fixes_rejected, driven, False,
                                      "the robot reports no CONFIG serial number: nothing kept")
        return CalibrationOutcome(cal, record, s.fixes_applied, s.fixes_rejected, driven, True,
                                  path=session.store.robot_path(record.serial))
    finally:
        with signals_deferred():
            if robot is not None:
                robot.close()       # zero velocity, motors off, CLOSE (idempotent)
            if camera_close is not None:
                camera_close()
            if emulator is not None and own_emulator:
                emulator.close()
        log.info("calibration of %s took %.1f s of wall time", name, time.perf_counter() - t0)


def _clock_and_emulator(cfg: LabConfig, name: str):
    rc = cfg.robots[name]
    if not rc.emulated:
        from .lab import WallClock

        return WallClock(), None
    from aria_link.clock import VirtualClock

    from .lab import WallClock, _start_emulator

    clock = VirtualClock() if cfg.clock == "virtual" else WallClock()
    return clock, _start_emulator(cfg, [name], clock)


def _camera(cfg: LabConfig, name: str, estimator: PoseEstimator, emulator, clock, bus=None):
    """(poll function or None, closer) of the configured camera, feeding ``name``'s fixes to ``estimator``.
    ``bus``: the team bus endpoint for a ``vision`` camera (default: one made from the configuration)."""
    c = cfg.camera
    if c.source == "vision":
        if emulator is not None:
            raise ValueError("rhlf calibrate sees emulated robots with camera.source = 'emulated' only")
        return None, _vision_fixes(cfg, name, estimator, bus)
    if c.source == "udp":
        from .camera_udp import CameraUdpReceiver

        def on_fix(rx) -> None:
            m = rx.msg
            if m.robot == name:
                estimator.add_fix(rx.t_image_local_s, m.x_m, m.y_m, m.theta_rad, m.cov)

        rx = CameraUdpReceiver(on_fix, host=c.udp_host, port=c.udp_port, clock=clock.now)
        rx.start()
        return None, rx.stop
    if emulator is None:
        raise ValueError("camera.source 'emulated' sees only emulated robots (emu:// ports)")
    from aria_link.emulator.camera import CeilingCamera, FieldOfView

    port = cfg.robots[name].port[len("emu://"):]
    cam = CeilingCamera(lambda: {name: emulator[port].true_pose}, clock=clock.now,
                        field_of_view=FieldOfView(-100, 100, -100, 100), frame_rate_hz=c.frame_rate_hz,
                        latency_s=c.latency_s, noise_std_m=c.noise_std_m, noise_std_rad=c.noise_std_rad, seed=c.seed)

    def poll(now: float) -> None:
        for f in cam.poll(now):
            estimator.add_fix(f.t_image_s, f.x_m, f.y_m, f.theta_rad, f.cov)

    return poll, (lambda: None)
