"""``rhlf run CONFIG.toml``: the formation runtime for a lab (real robots or the emulator), from a configuration."""
from __future__ import annotations

import argparse
import logging
import sys
from signal import Signals

from rhlf.recording import recording_available
from rhlf.runtime import recorder
from rhlf.runtime.config import ConfigError, load_lab_config
from rhlf.runtime.lab import ROLES, log_folder, recording_name, run_lab
from rhlf.runtime.outbox import logging_without_blocking
from rhlf.runtime.plots import plotting_available
from rhlf.runtime.signals import exit_status, signal_of

from .common import output_folder, seconds
from .exits import EXIT_USAGE, RuntimeFailure, fail
from .rhlf_recording import require_record_extra


def register(subparsers) -> None:
    """Add the ``run`` subcommand."""
    p = subparsers.add_parser(
        "run", help="run a formation from a lab configuration (real robots or the emulator)",
        description="Validate CONFIG.toml (robots and ports, scenario, gains, leader trajectory, camera, team bus; "
                    "an invalid configuration fails before anything moves, naming the field) and run it. "
                    "See examples/*.toml and hardware.md.")
    p.add_argument("config", help="the lab configuration (TOML)")
    p.add_argument("--role", choices=ROLES, default="all",
                   help="all (default): server and every agent here; server: group server and camera; "
                        "agent: one robot's agent (with --robot)")
    p.add_argument("--robot", help="the robot of --role agent")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="log folder (default: team.log_dir, else ./rhlf-run); the run says where it writes")
    p.add_argument("--duration", type=seconds, default=None, metavar="S", help="schedule time to run (s)")
    p.add_argument("--ros2", action="store_true",
                   help="the recording also carries ROS 2 encodings (nav_msgs/Odometry, geometry_msgs/Twist, "
                        "sensor_msgs/Range) for ros2 bag and PlotJuggler (docs/recording.md)")
    p.add_argument("--check", action="store_true", help="only validate the configuration and print a summary")
    p.add_argument("-v", "--verbose", action="store_true", help="log what the agents and the server do")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Handler of ``rhlf run`` (the diagnostic log goes through a queue: a control cycle never waits for a
    stalled terminal)."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    if args.ros2:
        require_record_extra()
        recorder.options.ros2 = True
    with logging_without_blocking(handler, logging.INFO if args.verbose else logging.WARNING):
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    try:
        cfg = load_lab_config(args.config)
    except ConfigError as exc:  # the file's own errors (unreadable, not TOML) name it already
        where = "" if exc.field == str(args.config) else f"invalid configuration {args.config}: "
        return fail("rhlf run", f"{where}{exc}", EXIT_USAGE)
    robots = ", ".join(f"{n} on {r.port}" for n, r in cfg.robots.items())
    print(f"rhlf run: team {cfg.name!r}, scenario {cfg.scenario.name}, gains {cfg.gains}, {cfg.clock} time, "
          f"bus {cfg.bus.backend}, camera {cfg.camera.source}; robots {robots}", file=sys.stderr)
    if args.check:
        return 0
    record = recording_available()
    if args.role != "server" or record:  # the server alone writes only its recording
        out = output_folder(log_folder(cfg, args.out),
                            "the log folder (--out)" if args.out else "the log folder (team.log_dir)")
        what = ("logs, summary.json" + (" and figures" if plotting_available() else "")
                if args.role == "all" else f"{args.robot}'s log" if args.role == "agent" else "")
        mcap = f"the recording {recording_name(cfg, args.role, args.robot)}" if record else ""
        print(f"rhlf run: writing {' and '.join(w for w in (what, mcap) if w)} to {out.resolve()}", file=sys.stderr)
    try:  # every robot opened so far has been stopped and closed on the way out
        result = run_lab(cfg, args.role, args.robot, args.out, args.duration, stream=sys.stderr)
    except RuntimeError as exc:  # an emulated team that could not connect or start
        raise RuntimeFailure(str(exc)) from exc
    except KeyboardInterrupt as exc:        # a signal before the run was under way; robots closed
        return _stopped(signal_of(exc), cfg, args)
    if result.signal is not None:
        return _stopped(result.signal, cfg, args)
    if result.document is not None and result.document.get("lost"):
        print(f"rhlf run: robots lost during the run: {', '.join(result.document['lost'])}", file=sys.stderr)
        return 1
    return 0


def _stopped(signum: int, cfg, args: argparse.Namespace) -> int:
    """One line saying which signal stopped what; the exit status 128 + the signal's number."""
    if args.role == "server":
        what = "the group server told every robot to stop"
    else:
        names = [args.robot] if args.role == "agent" else list(cfg.robots)
        what = f"{', '.join(names)} stopped (zero velocity, motors off, connection closed)"
    print(f"rhlf run: stopped by {Signals(signum).name}: {what}", file=sys.stderr)
    return exit_status(signum)
