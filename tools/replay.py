"""aria-replay: feed a capture back through the parser and the state tracking, offline.

    aria-replay robot.cap                 # summary: SIPs, time span, first and last pose, parser counts
    aria-replay robot.cap --json          # one JSON object per SIP, as aria-monitor --json prints them
    aria-replay run.mcap --link R2        # a robot's link from a run's MCAP recording (docs/recording.md)

The states are the ones the live client had (same times, same poses), so a capture from a real robot
reproduces its behaviour without the robot. ``--robot`` overrides the profile the capture names.
"""
from __future__ import annotations

import argparse
import math
import sys

from aria_link.client import RobotState, replay_records
from aria_link.link import iter_capture
from aria_link.profiles import ProfileError, load_profile
from aria_link.protocol import ParserStats

from .common import setup_logging, state_json
from .exits import ArgumentParser, RuntimeFailure, add_version, run_main


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="aria-replay", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_version(p)
    p.add_argument("capture", help="capture file (from aria-capture or --capture), or an MCAP recording of a run")
    p.add_argument("--link", metavar="ROBOT",
                   help="an MCAP recording's robot whose link to replay (default: the recording's only link)")
    p.add_argument("--robot", metavar="PROFILE", help="profile to decode with (default: the one the capture names)")
    p.add_argument("--json", action="store_true", help="one JSON object per SIP")
    p.add_argument("-v", "--verbose", action="count", default=0)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.verbose)
    profile = None
    if args.robot:
        try:
            profile = load_profile(args.robot)
        except ProfileError as exc:
            parser.error(f"--robot: {exc}")
    if args.link and not _is_recording(args.capture):
        parser.error(f"--link is for MCAP recordings; {args.capture} is not one")
    return run_main("aria-replay", lambda: _replay(args, profile))


def _replay(args: argparse.Namespace, profile) -> int:
    stats = ParserStats()
    first: RobotState | None = None
    last: RobotState | None = None
    count = 0
    try:
        for item in replay_records(_records(args), profile, stats):
            if not isinstance(item, RobotState):
                continue
            count += 1
            first = first or item
            last = item
            if args.json:
                print(state_json(item))
    except ValueError as exc:  # the file's content, not the command line: a runtime failure
        raise RuntimeFailure(str(exc)) from exc
    if not args.json:
        print(f"{args.capture}: {count} SIPs")
        if first is not None and last is not None:
            print(f"time     {first.t:.3f} .. {last.t:.3f} s ({last.t - first.t:.3f} s)")
            for label, s in (("first", first), ("last", last)):
                x, y, th = s.pose
                print(f"{label:8s} x {x:+.3f} m  y {y:+.3f} m  th {math.degrees(th):+.2f} deg  "
                      f"v {s.v:+.3f} m/s  battery {s.battery:.1f} V")
        print(f"parser   {stats.packets} packets, {stats.bad_checksum} bad checksums, "
              f"{stats.bytes_dropped} bytes dropped")
    return 0

def _is_recording(path: str) -> bool:
    from rhlf.recording.reader import is_recording
    return is_recording(path)


def _records(args: argparse.Namespace):
    """The capture's records, from a capture file or a recording's ``/ROBOT/link`` channel."""
    if not _is_recording(args.capture):
        return iter_capture(args.capture)
    try:
        from rhlf.recording.reader import capture_records
        return capture_records(args.capture, args.link)[1]
    except ImportError:
        raise RuntimeFailure("reading an MCAP recording needs the record extra: "
                             "pip install 'aria-link-rhlf[record]'") from None


if __name__ == "__main__":
    sys.exit(main())
