"""aria-monitor: watch a robot live: pose, velocities, battery, flags and sonar, refreshed every SIP.

    aria-monitor --port /dev/ttyUSB0
    aria-monitor --port socket://127.0.0.1:8101 --json --count 50

``--json`` prints one JSON object per SIP (one per line) with ``t`` (s), ``pose`` ([x m, y m, theta
rad]), ``v`` (m/s), ``w`` (rad/s), ``battery`` (V), ``motors_enabled``, ``stalled``, ``sonar`` (m per
disc, null until read) and more. The monitor never drives: it only keeps the link alive.
"""
from __future__ import annotations

import argparse
import sys

from aria_link.client import LinkState, RobotClosed, SipTimeout

from .common import add_link_options, check_link_options, connect, format_state, run_tool, setup_logging, state_json


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="aria-monitor", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_link_options(p)
    p.add_argument("--json", action="store_true", help="one JSON object per SIP instead of the live view")
    p.add_argument("--count", type=int, metavar="N", help="stop after N SIPs")
    p.add_argument("--seconds", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--sonar", choices=("on", "off"), help="switch the sonar on or off first")
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.verbose)
    check_link_options(parser, args)
    if args.count is not None and args.count < 1:
        parser.error(f"--count must be at least 1, got {args.count}")
    if args.seconds is not None and not args.seconds > 0:
        parser.error(f"--seconds must be positive, got {args.seconds}")
    live = not args.json and sys.stdout.isatty()

    def body() -> int:
        with connect(args) as robot:
            if args.sonar:
                robot.set_sonar(args.sonar == "on")
            seen = 0
            start = robot.clock.now()
            state = robot.state
            while True:
                if state is not None:
                    seen += 1
                    if args.json:
                        print(state_json(state), flush=True)
                    elif live:
                        sys.stdout.write("\x1b[H\x1b[2J" + "\n".join(format_state(state)) +
                                         f"\nlink {robot.link_state.value}   (Ctrl-C to quit)\n")
                        sys.stdout.flush()
                    else:
                        print(" | ".join(format_state(state)[:4]), flush=True)
                if args.count is not None and seen >= args.count:
                    return 0
                if args.seconds is not None and robot.clock.now() - start >= args.seconds:
                    return 0
                try:
                    state = robot.wait_for_sip(2.0)
                except SipTimeout:
                    state = None
                    if robot.link_state in (LinkState.LOST, LinkState.CLOSED):
                        print(f"aria-monitor: link {robot.link_state.value}: {robot.link_reason}", file=sys.stderr)
                except RobotClosed as exc:
                    print(f"aria-monitor: {exc}", file=sys.stderr)
                    return 1

    return run_tool("aria-monitor", body)


if __name__ == "__main__":
    sys.exit(main())
