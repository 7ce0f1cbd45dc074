"""Shared pieces of the serial-port tools: the common options and connecting from them.

Every live tool takes ``--port URL`` (a device such as ``/dev/ttyUSB0``, ``socket://HOST:PORT``, or any
URL pyserial opens), ``--baud`` (the rate to start at), ``--robot`` (a profile name or ``.p`` file that
overrides the one the robot's subtype selects), plus ``--autobaud``, ``--no-baud-switch``,
``--capture FILE`` and ``-v``. The port may also come from the environment variable ``ARIA_PORT``.
"""
from __future__ import annotations

import argparse
import json
import logging
import math
import os
import sys
from typing import Any

from aria_link.client import ConnectError, Robot, RobotState
from aria_link.link import SERIAL_RATES
from aria_link.profiles import ProfileError, load_profile


def add_link_options(parser: argparse.ArgumentParser) -> None:
    """Add ``--port``, ``--baud``, ``--robot`` and the other connection options."""
    g = parser.add_argument_group("connection")
    g.add_argument("--port", metavar="URL", default=os.environ.get("ARIA_PORT"),
                   help="serial device or pyserial URL, e.g. /dev/ttyUSB0, /dev/pts/3, socket://127.0.0.1:8101 "
                        "(default: $ARIA_PORT)")
    g.add_argument("--baud", type=int, default=9600, choices=SERIAL_RATES, metavar="RATE",
                   help="serial rate to connect at, one of %s (default 9600; ignored on TCP)"
                        % ", ".join(map(str, SERIAL_RATES)))
    g.add_argument("--robot", metavar="PROFILE",
                   help="robot profile to use instead of the one the robot's subtype selects: "
                        "p3dx-sh, p3dx, amigo-sh, amigo, or a path to an ARIA .p file")
    g.add_argument("--autobaud", action="store_true", help="find the robot's rate by trying every rate")
    g.add_argument("--no-baud-switch", action="store_true",
                   help="stay at --baud (do not switch to the profile's faster rate with HOSTBAUD)")
    g.add_argument("--params-dir", metavar="DIR", help="folder of ARIA .p files laid over the built-in profiles")
    g.add_argument("--capture", metavar="FILE", help="record every byte both ways, with timestamps, to FILE")
    g.add_argument("--sync-timeout", type=float, default=1.0, metavar="S",
                   help="seconds to wait for each SYNC reply during the handshake (default 1.0)")
    g.add_argument("-v", "--verbose", action="count", default=0, help="log more (-v info, -vv debug)")


def setup_logging(verbosity: int) -> None:
    level = logging.WARNING if verbosity <= 0 else logging.INFO if verbosity == 1 else logging.DEBUG
    logging.basicConfig(level=level, stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")


def check_link_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Fail early (argparse error, exit 2) on a missing port or an unknown profile."""
    if not args.port:
        parser.error("--port URL is required (or set ARIA_PORT), e.g. --port /dev/ttyUSB0")
    if args.robot:
        try:
            load_profile(args.robot)
        except ProfileError as exc:
            parser.error(f"--robot: {exc}")
    if not (args.sync_timeout > 0 and math.isfinite(args.sync_timeout)):
        parser.error(f"--sync-timeout must be a positive number of seconds, got {args.sync_timeout}")


def connect(args: argparse.Namespace, **options: Any) -> Robot:
    """Connect as the options say (extra keyword options go to :meth:`Robot.connect`)."""
    from aria_link.client import HandshakeOptions

    return Robot.connect(
        args.port, baud=args.baud, profile=args.robot, autobaud=args.autobaud,
        switch_baud=not args.no_baud_switch, params_dir=args.params_dir, capture=args.capture,
        handshake=HandshakeOptions(sync_timeout=args.sync_timeout), **options)


def fail(tool: str, message: str, code: int = 1) -> int:
    print(f"{tool}: error: {message}", file=sys.stderr)
    return code


def run_tool(tool: str, body) -> int:
    """Run ``body()`` and turn the usual failures into a message and an exit status
    (1: could not connect or the link failed; 130: interrupted)."""
    try:
        return body()
    except ConnectError as exc:
        return fail(tool, str(exc))
    except KeyboardInterrupt:
        print(f"{tool}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


def state_json(state: RobotState) -> str:
    """One SIP's state as one line of JSON (units: s, m, rad, m/s, rad/s, V)."""
    return json.dumps(state.as_dict(), separators=(",", ":"), allow_nan=False)


def format_state(state: RobotState) -> list[str]:
    """A human-readable view of a state, a few lines."""
    x, y, th = state.pose
    flags = [name for name, on in (("MOTORS", state.motors_enabled), ("STALL", state.stalled),
                                   ("ESTOP", state.estop), ("SONAR", state.sonar_enabled),
                                   ("MOVING", state.moving)) if on]
    lines = [
        f"t {state.t:10.3f} s   SIP #{state.sip_count}",
        f"pose  x {x:+8.3f} m   y {y:+8.3f} m   th {math.degrees(th):+9.2f} deg",
        f"vel   v {state.v:+7.3f} m/s   w {math.degrees(state.w):+7.2f} deg/s   "
        f"wheels {state.left_wheel:+.3f} / {state.right_wheel:+.3f} m/s",
        f"battery {state.battery:5.1f} V   flags {' '.join(flags) or '-'}"
        f"   bumpers front {state.front_bumpers:07b} rear {state.rear_bumpers:07b}",
    ]
    if state.sonar:
        cells = ["  -  " if r is None else f"{r:5.2f}" for r in state.sonar]
        for i in range(0, len(cells), 8):
            lines.append(f"sonar {i:2d}-{min(i + 7, len(cells) - 1):2d} (m) " + " ".join(cells[i:i + 8]))
    return lines
