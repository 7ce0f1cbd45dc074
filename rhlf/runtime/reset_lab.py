"""``rhlf reset CONFIG``: the lab's robots back to the scenario's start poses (:mod:`rhlf.runtime.reset`), in real time.

Where each robot stands: with a camera (``udp``: the image workstation's fixes; ``vision``: the camera
workstations' fixes on the team bus, this process listening where the group server would) its fixes
initialise and correct its estimate; without one (``none``) the last pose of it in the latest run logs (the
log folder of the configuration, or ``--from-log``) is where it stands, and odometry carries it from there.
Robots on ``emu://`` ports are not reset: a new emulator puts them at their start poses.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Mapping, TextIO

import numpy as np

from aria_link.client.robot import Robot

from rhlf.control.geometry import Pose
from rhlf.estimation.estimator import PoseEstimator

from .config import LabConfig
from .lab import WallClock, _own_limits, bus_factory, log_folder
from .messages import fix_args
from .reset import ResetDriver, ResetFailed, ResetSettings, wait_initialised
from .reset_plan import RobotPath, plan_reset
from .runlog import read_run_csv

__all__ = ["ResetOutcome", "last_poses", "reset_lab"]

log = logging.getLogger(__name__)

#: How long (s) the camera has to see every robot before the reset gives up.
CAMERA_WAIT_S = 10.0


@dataclass
class ResetOutcome:
    """The plan that was (or, with ``dry_run``, would be) driven and where every robot ended (world, m, rad)."""

    plan: list[RobotPath]
    final: dict[str, Pose]


def last_poses(paths: Iterable[str | Path]) -> dict[str, Pose]:
    """Each robot's last estimated pose (m, rad) in run logs (CSV files, or folders of them; a later file wins)."""
    files: list[Path] = []
    for p in map(Path, paths):
        files.extend(sorted(p.glob("*.csv")) if p.is_dir() else [p] if p.is_file() else [])
    out: dict[str, Pose] = {}
    for f in sorted(files, key=lambda f: f.stat().st_mtime):
        try:
            tracks = read_run_csv(f)
        except (OSError, KeyError, ValueError) as exc:
            raise ValueError(f"{f}: not a run log: {exc}") from None
        for name, tr in tracks.items():
            if "x" not in tr.columns:
                continue
            ok = np.isfinite(tr["x"]) & np.isfinite(tr["y"]) & np.isfinite(tr["theta"])
            if ok.any():
                k = int(np.flatnonzero(ok)[-1])
                out[name] = Pose(float(tr["x"][k]), float(tr["y"][k]), float(tr["theta"][k]))
    return out


def _camera_feed(cfg: LabConfig, estimators: Mapping[str, PoseEstimator], clock) -> Callable[[], None]:
    """Start feeding the configured camera's fixes to the estimators; returns its closer."""
    c = cfg.camera
    if c.source == "udp":
        from .camera_udp import CameraUdpReceiver

        def on_fix(rx) -> None:
            m = rx.msg
            if m.robot in estimators:
                estimators[m.robot].add_fix(rx.t_image_local_s, m.x_m, m.y_m, m.theta_rad, m.cov)

        rx = CameraUdpReceiver(on_fix, host=c.udp_host, port=c.udp_port, clock=clock.now)
        rx.start()
        return rx.stop
    bus = bus_factory(cfg)(cfg.server_id)    # where the camera workstations find the group server

    def on_bus_fix(msg) -> None:
        b = msg.body
        if msg.sender in c.ids and b["robot"] in estimators:
            t, x, y, th, cov = fix_args(b, 0.01, math.radians(1.0))
            estimators[b["robot"]].add_fix(t, x, y, th, cov, camera=msg.sender)

    bus.subscribe("fix", on_bus_fix)
    return bus.close


def _where(cfg: LabConfig, from_log: list[str] | None) -> dict[str, Pose]:
    folders = from_log or [str(log_folder(cfg))]
    poses = last_poses(folders)
    missing = [n for n in cfg.robots if n not in poses]
    if missing:
        raise ValueError(f"no pose of {', '.join(missing)} in the run logs of {', '.join(folders)}: give the last "
                         "run's log with --from-log (without a camera, the reset starts from where the log left "
                         "each robot)")
    return {n: poses[n] for n in cfg.robots}


def reset_lab(cfg: LabConfig, from_log: list[str] | None = None, dry_run: bool = False,
              settings: ResetSettings | None = None, stream: TextIO | None = None) -> ResetOutcome:
    """Reset the configured robots (see the module docstring); ``dry_run``: plan only, nothing moves. Raises
    ValueError for what the operator must fix (no pose known, no collision-free plan), ResetFailed when a
    robot failed on its way, KeyboardInterrupt for a signal; every robot is stopped and closed on every exit."""
    emulated = [n for n, r in cfg.robots.items() if r.emulated]
    if emulated:
        raise ValueError(f"{', '.join(emulated)} on emu:// ports: a new emulator puts them at their start poses; "
                         "reset robots on serial or socket:// ports (aria-emulator --tcp for the emulator)")
    if cfg.camera.source == "emulated":
        raise ValueError("camera source emulated sees only the built-in emulator's robots: use none, udp or vision")
    s = settings or ResetSettings()
    known = _where(cfg, from_log) if cfg.camera.source == "none" else None
    clock = WallClock()
    robots: dict[str, Robot] = {}
    close_camera = None
    try:
        for n, rc in cfg.robots.items():
            robots[n] = Robot.connect(rc.port, baud=rc.baud, profile=rc.profile, clock=clock, name=n,
                                      handle_signals=False)
        estimators = {n: PoseEstimator() for n in robots}
        limits = {n: _own_limits(n, r, cfg.robots[n].limits) for n, r in robots.items()}
        driver = ResetDriver(robots, estimators, limits, s)
        if known is not None:
            if not driver.wait_cycles(2, 5.0):
                raise ResetFailed("no data from every robot within 5 s: check the cables and power")
            for n in robots:          # where the last run left it; odometry from here on
                estimators[n].initialise(known[n].x, known[n].y, known[n].theta)
        else:
            close_camera = _camera_feed(cfg, estimators, clock)
            unseen = wait_initialised(estimators, CAMERA_WAIT_S, None)
            if unseen:
                raise ValueError(f"the camera did not see {', '.join(unseen)} within {CAMERA_WAIT_S:g} s: put each "
                                 "robot in a camera's field of view with its marker uncovered (is the camera "
                                 "running?)")
        current = {n: driver.pose(n) for n in robots}
        plan = plan_reset(current, {n: cfg.scenario.robots[n] for n in robots},
                          {n: r.profile.radius_m for n, r in robots.items()}, s.margin_m)
        if stream is not None:
            for p in plan:
                stream.write(_describe(p) + "\n")
            stream.flush()
        final = current if dry_run else driver.run(plan)
        return ResetOutcome(plan, final)
    finally:
        for r in robots.values():          # zero, motors off, CLOSE
            r.close()
        if close_camera is not None:
            close_camera()


def _describe(p: RobotPath) -> str:
    moves = len(p.points)
    return (f"{p.robot}: from ({p.start.x:.2f}, {p.start.y:.2f}) m, {math.degrees(p.start.theta):.0f} deg to "
            f"({p.points[-1][0]:.2f}, {p.points[-1][1]:.2f}) m, {math.degrees(p.heading):.0f} deg: "
            f"{moves} straight move{'s' if moves > 1 else ''}, {p.length_m:.2f} m")
