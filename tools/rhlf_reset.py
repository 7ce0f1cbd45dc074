"""``rhlf reset CONFIG.toml``: between trials, every robot back to its scenario start pose, one at a time."""
from __future__ import annotations

import argparse
import logging
import math
import sys
from signal import Signals

from rhlf.runtime.config import ConfigError, load_lab_config
from rhlf.runtime.reset import ResetFailed, ResetSettings
from rhlf.runtime.reset_lab import reset_lab
from rhlf.runtime.reset_plan import ResetError
from rhlf.runtime.signals import exit_status, signal_of, stop_signals

from .exits import EXIT_USAGE, RuntimeFailure, fail


def _speed(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not 0 < v <= 0.3:
        raise argparse.ArgumentTypeError(f"must be a speed in (0, 0.3] m/s, got {text!r}")
    return v


def register(subparsers) -> None:
    """Add the ``reset`` subcommand."""
    p = subparsers.add_parser(
        "reset", help="drive every robot back to its scenario start pose (between trials)",
        description="Drive every robot of CONFIG.toml back to its scenario start pose, one robot at a time, along "
                    "straight moves (turn, drive, turn) that keep clear of the other robots, slowly. Where each "
                    "robot stands comes from the camera, or without one from the last run's log and odometry. "
                    "Refuses, naming the robots, when no collision-free order exists. Ctrl-C, SIGTERM, SIGHUP, "
                    "SIGQUIT, a lost link or an error stop every robot (status 128 + the signal's number, 1).")
    p.add_argument("config", help="the lab configuration (TOML)")
    p.add_argument("--from-log", action="append", metavar="PATH",
                   help="without a camera: the last run's log (CSV file or folder; default: the configuration's "
                        "log folder); may be given more than once")
    p.add_argument("--speed", type=_speed, default=0.15, metavar="M/S", help="driving speed (default 0.15 m/s)")
    p.add_argument("--dry-run", action="store_true", help="print the plan; nothing moves")
    p.add_argument("-v", "--verbose", action="store_true", help="log what the reset does")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Handler of ``rhlf reset``."""
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        cfg = load_lab_config(args.config)
    except ConfigError as exc:
        where = "" if exc.field == str(args.config) else f"invalid configuration {args.config}: "
        return fail("rhlf reset", f"{where}{exc}", EXIT_USAGE)
    try:
        with stop_signals():
            out = reset_lab(cfg, args.from_log, args.dry_run, ResetSettings(v_mps=args.speed), stream=sys.stdout)
    except ResetError as exc:
        raise RuntimeFailure(str(exc)) from None
    except ResetFailed as exc:
        raise RuntimeFailure(f"{exc}; every robot stopped") from None
    except KeyboardInterrupt as exc:
        signum = signal_of(exc)
        print(f"rhlf reset: stopped by {Signals(signum).name}: {', '.join(cfg.robots)} stopped (zero velocity, "
              "motors off, connection closed)", file=sys.stderr)
        return exit_status(signum)
    if args.dry_run:
        print("rhlf reset: dry run, nothing moved")
        return 0
    errs = []
    for n, p in out.final.items():
        start = cfg.scenario.robots[n]
        errs.append(f"{n} {100 * math.hypot(p.x - start.x, p.y - start.y):.1f} cm, "
                    f"{abs(math.degrees(math.remainder(p.theta - start.theta, math.tau))):.1f} deg")
    print(f"rhlf reset: every robot at its start pose ({'; '.join(errs)} off by its estimate)")
    return 0
