"""``rhlf run CONFIG.toml``: the formation runtime for a lab, from a validated :class:`~rhlf.runtime.config.LabConfig`.

Roles (one process may play all of them):

``all`` (default)
    The group server, the camera source and every robot's agent in this process: robots cabled to one PC, or
    the built-in emulator (``emu://`` ports). With ``team.clock = "virtual"`` (emulated robots only) the run is
    the demo's deterministic lock-step, faster than real time.
``server``
    The group server and the camera source (``udp``: fixes from the image workstation; ``vision``: the camera
    workstations, ``rhlf camera run``, publish their fixes on the team bus themselves, under the ids of
    ``camera.ids``, and the agents accept them; ``none``: no camera, the agents start from the scenario's
    initial poses). It reads operator lines from standard input:
    ``stop`` stops the group, ``resume`` resumes every robot (the schedule continues where it paused), and with
    ``leader.source = "teleop"`` lines ``V W`` (m/s, rad/s) are the group leader's teleoperation stream: each
    line is one sample, forwarded once, so they must come at 5 Hz or more (a joystick program piped in) or the
    leader's dead-man stops it. The start waits for every agent's preflight; what blocks it is printed.
``agent``
    One robot's agent (``--robot NAME``): its client on its port, its estimator, its control loop.

Every role stops its robots on every way out (end of the run, SIGINT (Ctrl-C), SIGTERM, SIGHUP, SIGQUIT, an
error, a start-up step that fails after some robot connected): agents close their clients (zero velocity,
motors off, CLOSE); the server, when it exits, first sends ``stop`` to everyone.
Every agent stops and holds when the server's heartbeat is silent for ``team.server_timeout_s``, and stays so
until the (restarted) server's ``resume``. Time: team time (:class:`WallClock`, seconds since the epoch,
advanced by the monotonic clock so that a step of the wall clock changes no timer) in real runs, so agents on
different computers compare posture times; keep the lab's clocks synchronised (chrony, ``hardware.md``): each
agent measures its offset to the server and refuses to start beyond ``team.max_clock_offset_s``.
"""
from __future__ import annotations

import gc
import logging
import math
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from signal import Signals
from typing import TextIO

from aria_link.client.robot import Robot
from aria_link.clock import RealClock

from rhlf.control.law import Limits
from rhlf.formation.leader import LeaderProgram

from .agent import AgentSettings, RobotAgent, make_core
from .assembly import camera_poll, emulated_camera, emulated_robots
from .bus import InProcessBus, InProcessHub, TeamBus
from .bus_keys import EVERYTHING
from .config import LabConfig
from .demo import write_summary
from .emulated import CameraSettings, EmulatedTeam, TeamSettings, narrow_watch
from .guard import NEIGHBOUR_RADIUS_M
from .limits import LimitsTable, describe, lowered, raised_by, robot_limits
from .messages import Codec
from .plots import plot_run, plotting_available
from .recorder import closing_recording, lab_metadata, open_recording
from .report import run_document, summary_table
from .runlog import RunLog, read_run_csv
from .server import Fix, GroupServer
from .signals import signal_of, signals_deferred, stop_signals
from .version import code_version

log = logging.getLogger(__name__)

ROLES = ("all", "server", "agent")


class WallClock(RealClock):
    """Team time (s since the epoch) that no step of the wall clock moves: the wall clock read once, when the
    clock is made, then advanced by the monotonic clock.

    Every local timer of a run (the client's command and link timeouts and heartbeat, missed-SIP cycles,
    staleness, the server's lost-robot timer) takes differences of :meth:`now`, so a wall clock stepped by
    hand or by a time daemon neither trips one nor holds one off; the rate still follows chrony's (on Linux
    the monotonic clock is slewed with the wall clock, never stepped). The stamps shared between machines are
    therefore each process's wall time at its start plus the time elapsed since, which agree across machines
    as long as their wall clocks agreed when the processes started (``hardware.md``: chrony).
    """

    def __init__(self) -> None:
        self._epoch = time.time() - time.monotonic()

    def now(self) -> float:
        return self._epoch + time.monotonic()


@dataclass
class LabResult:
    """What a run left: its document (None for an agent-only or server-only role), log file, wall time (s)."""

    document: dict | None
    log_path: Path | None
    wall_s: float
    events: list = field(default_factory=list)
    signal: int | None = None
    """The signal that ended the run (Ctrl-C is SIGINT), None when it ended otherwise."""


def bus_factory(cfg: LabConfig, hub: InProcessHub | None = None):
    """A function making the bus endpoint of one component (the server's id or a robot name)."""
    codec = Codec(cfg.bus.team_key)
    if cfg.bus.backend == "inprocess":
        hub = hub or InProcessHub()
        return lambda name: InProcessBus(hub, cfg.prefix, codec)
    from .zenoh_bus import ZenohBus
    return lambda name: ZenohBus(cfg.bus.server if name == cfg.server_id else cfg.bus.member(name), cfg.prefix, codec)


#: The log folder of a run that names none (neither ``--out`` nor ``team.log_dir``), under the current directory.
DEFAULT_LOG_DIR = "rhlf-run"


def log_folder(cfg: LabConfig, out_dir: str | Path | None = None) -> Path:
    """Where a run writes its CSV logs (and, with role ``all``, summary.json and figures): ``out_dir``, else
    ``team.log_dir``, else :data:`DEFAULT_LOG_DIR`."""
    return Path(out_dir or cfg.log_dir or DEFAULT_LOG_DIR)


def recording_name(cfg: LabConfig, role: str, robot: str | None = None) -> str:
    """The file name of a process's MCAP recording in the log folder: the CSV log's stem (role ``all``),
    ``TEAM_server.mcap`` or ``TEAM_ROBOT.mcap`` (``rhlf collect`` looks for these)."""
    if role == "all":
        return f"{cfg.name}_{cfg.scenario.name}_{cfg.gains}.mcap"
    return f"{cfg.name}_{robot if role == 'agent' else 'server'}.mcap"


def run_lab(cfg: LabConfig, role: str = "all", robot: str | None = None, out_dir: str | Path | None = None,
            duration_s: float | None = None, stream: TextIO | None = None,
            stop: threading.Event | None = None) -> LabResult:
    """Run the configured team (see the module docstring). ``stop`` ends a real-time run early; so do SIGINT,
    SIGTERM, SIGHUP and SIGQUIT (:func:`~rhlf.runtime.signals.stop_signals`), after which every robot of this
    process is stopped and closed and :attr:`LabResult.signal` names the signal. A KeyboardInterrupt that
    arrives before the run is under way (while the virtual team connects) propagates, robots closed."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}, got {role!r}")
    if role == "agent" and robot not in cfg.robots:
        raise ValueError(f"--role agent needs --robot, one of {', '.join(cfg.robots)}")
    if role != "all" and any(r.emulated for r in cfg.robots.values()):
        raise ValueError("emu:// robots live inside one process: run them with --role all (or use the TCP emulator, "
                         "aria-emulator --tcp, and socket:// ports)")
    out = log_folder(cfg, out_dir)
    duration = duration_s if duration_s is not None else cfg.duration_s
    with stop_signals():
        if role == "all" and cfg.clock == "virtual":
            return _run_virtual(cfg, out, duration, stream, stop)
        return _run_real_time(cfg, role, robot, out, duration, stream, stop)


def _team_settings(cfg: LabConfig) -> TeamSettings:
    profiles = {n: r.profile for n, r in cfg.robots.items() if r.profile}
    c = cfg.camera
    return TeamSettings(gains=cfg.gains, bearing=cfg.bearing, profiles=profiles, faults=dict(cfg.emulator_faults),
                        seed=cfg.emulator_seed, stale_after_s=cfg.stale_after_s, lost_after_s=cfg.lost_after_s,
                        leader_program=cfg.leader_program, error_noise=cfg.error_noise, calibration=cfg.calibration,
                        server_timeout_s=cfg.server_timeout_s, command_window_s=cfg.command_window_s,
                        max_clock_offset_s=cfg.max_clock_offset_s, resume_ramp_s=cfg.resume_ramp_s,
                        telemetry=cfg.telemetry,
                        camera=CameraSettings(frame_rate_hz=c.frame_rate_hz, latency_s=c.latency_s,
                                              noise_std_m=c.noise_std_m, noise_std_rad=c.noise_std_rad, seed=c.seed))


def _finish(cfg: LabConfig, csv_path: Path, out: Path, extra: dict, stream: TextIO | None) -> dict:
    tracks = read_run_csv(csv_path)
    doc = run_document(cfg.scenario, cfg.gains, cfg.bearing.value, tracks, extra)
    write_summary(out, [doc])
    if plotting_available():
        plot_run(cfg.scenario, tracks, out, csv_path.stem, f"{cfg.name}: {cfg.scenario.name}, {cfg.gains} gains",
                 cfg.bearing, LeaderProgram(()) if cfg.leader_source == "teleop" else cfg.leader_program)
    if stream is not None:
        stream.write(summary_table([doc]) + "\n")
    return doc


def _run_virtual(cfg: LabConfig, out: Path, duration: float, stream: TextIO | None,
                 stop: threading.Event | None) -> LabResult:
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / f"{cfg.name}_{cfg.scenario.name}_{cfg.gains}.csv"
    wall0 = time.perf_counter()
    recording = open_recording(csv_path.with_suffix(".mcap"), lab_metadata(cfg, "all"))
    with closing_recording(recording), RunLog(csv_path) as runlog, \
            EmulatedTeam(cfg.scenario, _team_settings(cfg), runlog, bus_factory(cfg), cfg.server_id,
                         recording=recording) as team:
        outcome = team.run(duration, _progress(stream), stop)
        lost_sips = dict(team.lost_sips)
    wall = time.perf_counter() - wall0
    extra = {"experiment": cfg.name, "title": cfg.source, "wall_time_s": wall, "t_end": outcome.t_end,
             "interrupted": outcome.interrupted, "lost": outcome.lost,
             "events": [[round(t, 3), r, x] for t, r, x in outcome.events], "lost_sips": lost_sips,
             "log": csv_path.name}
    return LabResult(_finish(cfg, csv_path, out, extra, stream), csv_path, wall, outcome.events, outcome.signal)


def _progress(stream: TextIO | None):
    """``report(t, duration)`` prints the schedule time every 10 s; ``report.waiting(names, wall)`` names the
    robots the server still waits for, every 5 s of wall time (so a run that cannot start says why)."""
    state = {"next": 0.0, "next_wait": 5.0}

    def report(t: float, duration: float) -> None:
        if stream is not None and (t >= state["next"] or t >= duration - 1e-9):
            stream.write(f"t = {t:6.1f}/{duration:.0f} s\n")
            stream.flush()
            state["next"] = t + 10.0

    def waiting(names: list[str], wall: float, problems: list[str] = (), paused: float | None = None) -> None:
        if stream is None or not (names or problems or paused is not None) or wall < state["next_wait"]:
            return
        if names:
            stream.write(f"waiting {wall:.0f} s for {', '.join(names)}: no state heard yet (is its agent running, "
                         f"on the same bus?)\n")
        elif problems:
            for p in problems:
                stream.write(f"not starting: {p}\n")
        else:
            stream.write(f"the team is holding at schedule time {paused:.1f} s: type 'resume' to continue it\n")
        stream.flush()
        state["next_wait"] = wall + 5.0
    report.waiting = waiting
    return report


def _camera_check(cfg: LabConfig):
    """The camera workstation's calibrations as the server's preflight check, when the config names it."""
    if cfg.camera.station is None:
        return None
    from .camera_preflight import CameraPreflight
    return CameraPreflight(cfg.camera.station, cfg.scenario.schedule.robots, cfg.camera.ids)


def _camera_source(cfg: LabConfig, server: GroupServer, truth=None, clock=None):
    """Start the configured camera source feeding ``server``; returns (poll function or None, closer)."""
    c = cfg.camera
    if c.source == "udp":
        from .camera_udp import CameraUdpReceiver

        def on_fix(rx) -> None:
            m = rx.msg
            std_m = math.sqrt(m.cov[0][0]) if m.cov else None
            std_r = math.sqrt(m.cov[2][2]) if m.cov and len(m.cov) == 3 else None
            server.add_fix(Fix(m.robot, rx.t_image_local_s, m.x_m, m.y_m, m.theta_rad, std_m, std_r))

        rx = CameraUdpReceiver(on_fix, host=c.udp_host, port=c.udp_port, clock=clock.now if clock else time.time)
        rx.start()
        return None, rx.stop
    if c.source == "emulated":
        cam = emulated_camera(truth, clock.now, c.frame_rate_hz, c.latency_s, c.noise_std_m, c.noise_std_rad, c.seed)
        return camera_poll(cam), (lambda: None)
    return None, (lambda: None)


def _operator_console(server: GroupServer, stream_in: TextIO, stop: threading.Event, teleop: bool) -> threading.Thread:
    """Read operator lines from ``stream_in``: ``stop`` (stop the group), ``resume`` (resume every robot), and with
    a teleoperated leader ``V W`` (m/s, rad/s): one sample of the teleoperation stream each, forwarded once and
    never repeated (an empty line: zero), so the lines must come at 5 Hz or more (a joystick program piped in)
    or the leader's dead-man stops it."""
    def lines():
        try:
            yield from stream_in
        except (OSError, ValueError):       # no readable standard input (a service, a test harness)
            return

    def main() -> None:
        for line in lines():
            if stop.is_set():
                return
            parts = line.split()
            word = parts[0].lower() if parts else ""
            if word == "stop":
                server.stop_group("operator's stop")
                continue
            if word == "resume":
                server.resume()
                continue
            if not teleop:
                log.warning("operator: commands are 'stop' and 'resume', got %r", line.strip())
                continue
            try:
                v, w = (float(parts[0]), float(parts[1]) if len(parts) > 1 else 0.0) if parts else (0.0, 0.0)
            except ValueError:
                log.warning("teleop: expected 'V W' in m/s and rad/s, 'stop' or 'resume', got %r", line.strip())
                continue
            if math.isfinite(v) and math.isfinite(w):
                server.teleop(v, w)
    th = threading.Thread(target=main, name="operator-stdin", daemon=True)
    th.start()
    return th


def _freeze_startup_objects() -> None:
    """Collect once, then move every object made so far (modules, profiles, buffers: the bulk of the heap) out
    of the collector's sight (:func:`gc.freeze`), so that a full collection during the run scans only what the
    run makes. A full collection of such a process (numpy, scipy, numba, the emulator) was measured at
    20-170 ms, a control cycle or more; :func:`gc.unfreeze` when the run ends."""
    gc.collect()
    gc.freeze()


def _start_emulator(cfg: LabConfig, emulated: list[str], clock):
    """The built-in emulator for the ``emu://`` robots, in real time, SIP phases as configured."""
    from aria_link.emulator import Emulator
    specs = emulated_robots(cfg.scenario, emulated, {n: cfg.robots[n].profile for n in emulated},
                            cfg.emulator_faults, {n: cfg.robots[n].port[len("emu://"):] for n in emulated},
                            cfg.emulator_sip_phases)
    return Emulator(specs, "inproc", clock=clock, seed=cfg.emulator_seed, walls=cfg.scenario.walls)


def _own_limits(name: str, robot: Robot, table: LimitsTable | None) -> Limits:
    """The robot's own limits (its profile's and CONFIG's), lowered by its ``[robots.NAME.limits]``."""
    own = robot_limits(robot.profile, robot.config)
    if table is not None:
        for key in raised_by(own, table):
            log.warning("robots.%s.limits.%s = %g is above the robot's own limit; the robot's is kept", name, key,
                        getattr(table, key))
        own = lowered(own, table)
    log.info("%s: limits %s", name, describe(own))
    return own


def _log_bus(bus: TeamBus, when: str) -> None:
    """Log what ``bus`` received so far (``-v``; benchmarks/lab_layout.py reads it)."""
    st = bus.stats
    log.info("team bus %s: received %d messages (%d bytes, %d rejected) in %.1f s", when, st.received,
             st.bytes_received, st.rejected, time.monotonic() - bus.opened_s)


def _stop_everything(server: GroupServer | None, agents: dict[str, RobotAgent], robots: list[Robot],
                     reason: str) -> None:
    """Tell the team to stop, close every agent (its robot stopped, motors off, CLOSE), then every robot that
    connected before a later start-up step failed (closing is idempotent)."""
    if server is not None:
        try:
            server.command("stop", "*")
        except Exception:  # noqa: BLE001 - a bus already gone must not keep the agents from stopping
            log.exception("could not send the group stop")
    for a in agents.values():
        a.close(reason)
    for r in robots:
        r.close()


def _run_real_time(cfg: LabConfig, role: str, only: str | None, out: Path, duration: float,
                   stream: TextIO | None, stop: threading.Event | None) -> LabResult:
    stop = stop or threading.Event()
    clock = WallClock()
    make_bus = bus_factory(cfg)
    buses: list[TeamBus] = []
    closers: list = []
    agents: dict[str, RobotAgent] = {}
    robots: list[Robot] = []
    ended_by: int | None = None
    server: GroupServer | None = None
    emulator = None
    runlog: RunLog | None = None
    csv_path: Path | None = None
    wall0 = time.perf_counter()
    names = list(cfg.robots) if role == "all" else ([only] if role == "agent" else [])
    recording = open_recording(out / recording_name(cfg, role, only), lab_metadata(cfg, f"{role} {only or ''}".strip()),
                               clock.now)
    if recording is not None:
        logging.getLogger().addHandler(recording.log_handler())
    try:
        if names and any(cfg.robots[n].emulated for n in names):
            emulator = _start_emulator(cfg, [n for n in names if cfg.robots[n].emulated], clock)
        if role in ("all", "server"):
            buses.append(make_bus(cfg.server_id))
            server = GroupServer(cfg.server_id, buses[-1], cfg.scenario.schedule, clock.now,
                                 lost_after_s=cfg.lost_after_s, start_delay_s=cfg.scenario.dt,
                                 heartbeat_period_s=cfg.heartbeat_period_s, config_hash=cfg.config_hash,
                                 code_version=code_version(), camera_required=cfg.camera.source != "none",
                                 camera_ids=cfg.camera.ids, camera_check=_camera_check(cfg),
                                 narrow=narrow_watch(cfg.scenario),
                                 neighbour_radius_m=NEIGHBOUR_RADIUS_M if cfg.scenario.walls else None)
            if recording is not None:       # the recording keeps every message of the team, the server's own too
                buses[-1].set_interest(EVERYTHING)
                buses[-1].subscribe(None, recording.on_bus)
            truth = None
            if emulator is not None:
                port_to_name = {cfg.robots[n].port[len("emu://"):]: n for n in names if cfg.robots[n].emulated}
                truth = lambda: {port_to_name[k]: v for k, v in emulator.true_poses().items()}  # noqa: E731
            poll, close_camera = _camera_source(cfg, server, truth, clock)
            server.camera_poll = poll
            closers.append(close_camera)
            if sys.stdin is not None and not sys.stdin.closed:
                _operator_console(server, sys.stdin, stop, cfg.leader_source == "teleop")
        if names:
            out.mkdir(parents=True, exist_ok=True)
            csv_path = out / (f"{cfg.name}_{cfg.scenario.name}_{cfg.gains}.csv" if role == "all"
                              else f"{cfg.name}_{only}.csv")
            runlog = RunLog(csv_path)
            settings = AgentSettings(stale_after_s=cfg.stale_after_s, dt=cfg.scenario.dt, server_id=cfg.server_id,
                                     camera_ids=cfg.camera.ids,
                                     server_timeout_s=cfg.server_timeout_s, command_window_s=cfg.command_window_s,
                                     max_clock_offset_s=cfg.max_clock_offset_s, config_hash=cfg.config_hash,
                                     code_version=code_version(), avoidance=bool(cfg.scenario.walls),
                                     telemetry=cfg.telemetry)
            for n in names:
                rc = cfg.robots[n]
                robot = Robot.connect(rc.port, baud=rc.baud, profile=rc.profile, clock=clock, name=n,
                                      handle_signals=False, capture=recording.link(n) if recording else None)
                robots.append(robot)        # closed on the way out even if a later step fails
                core = make_core(n, cfg.scenario.schedule, cfg.gains,
                                 None if cfg.leader_source == "teleop" else cfg.leader_program,
                                 limits=_own_limits(n, robot, rc.limits), bearing=cfg.bearing, dt=cfg.scenario.dt,
                                 end_s=duration, error_noise=cfg.error_noise, teleop_timeout_s=cfg.teleop_timeout_s,
                                 resume_ramp_s=cfg.resume_ramp_s)
                buses.append(make_bus(n))
                truth_n = (lambda port=rc.port[len("emu://"):]: emulator[port].true_pose) \
                    if emulator is not None and rc.emulated else None
                cal = cfg.calibration[n] if cfg.calibration is not None else None
                agents[n] = RobotAgent(n, robot, buses[-1], core, replace(settings, calibration=cal), runlog, truth_n,
                                       initial_pose=cfg.scenario.robots[n] if cfg.camera.source == "none" else None,
                                       observer=recording)
                if recording is not None and role == "agent":
                    recording.now = agents[n].team_now      # stamps on the team's clock, as the agent's own
        report = _progress(stream)
        started = False
        _freeze_startup_objects()
        next_step = clock.now()
        while not stop.is_set():
            if server is not None:
                server.step()
                if server.t0 is not None:
                    ts = server.schedule_time()        # stands still while the team holds
                    report(max(ts, 0.0), duration)
                    if ts >= duration:
                        break
                else:
                    report.waiting(server.waiting_for(), time.perf_counter() - wall0, server.preflight_problems(),
                                   server.paused_at())
            elif agents:
                a = next(iter(agents.values()))
                if a.core.t0 is not None and not started:
                    started = True
                    for b in buses:
                        _log_bus(b, "at the start")
                if a.closed or (a.core.t0 is not None and a.paused_at is None and a.team_now() - a.core.t0 >= duration):
                    break
            next_step += cfg.scenario.dt
            delay = next_step - clock.now()
            if delay > 0:
                stop.wait(delay)
            else:
                next_step = clock.now()
    except KeyboardInterrupt as exc:
        ended_by = signal_of(exc)
        log.warning("%s: stopping every robot", exc or "interrupted")
    finally:
        with signals_deferred():
            gc.unfreeze()
            _stop_everything(server, agents, robots, "run ended" if ended_by is None
                             else f"stopped by {Signals(ended_by).name}")
            if server is not None:
                server.command("shutdown", "*")
            for c in closers:
                c()
            for b in buses:
                _log_bus(b, "at the end")
                b.close()
            if emulator is not None:
                emulator.close()
            if runlog is not None:
                runlog.close()
            if recording is not None:
                recording.close()
    wall = time.perf_counter() - wall0
    t0 = (server.t0 if server is not None else next((a.core.t0 for a in agents.values()), None)) or 0.0
    events = sorted([(t - t0, n, x) for t, n, x in (server.lost_events if server else [])]
                    + [(t - t0, n, x) for n, a in agents.items() for t, x in a.events])
    doc = None
    if role == "all" and csv_path is not None and csv_path.stat().st_size > 0:
        extra = {"experiment": cfg.name, "title": cfg.source, "wall_time_s": wall, "interrupted": stop.is_set() or ended_by is not None,
                 "lost": sorted({r for _, r, w in (server.lost_events if server else []) if w.startswith("lost")}),
                 "events": [[round(t, 3), r, x] for t, r, x in events], "log": csv_path.name}
        try:
            doc = _finish(cfg, csv_path, out, extra, stream)
        except (ValueError, KeyError) as exc:        # too short a run to measure
            log.warning("no metrics for this run: %s", exc)
    return LabResult(doc, csv_path, wall, events, ended_by)
