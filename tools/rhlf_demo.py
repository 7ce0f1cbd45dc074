"""``rhlf demo``: the paper's three formation experiments on emulated robots over the real protocol."""
from __future__ import annotations

import argparse
import logging
import sys
import time
from signal import Signals

from rhlf.runtime import recorder
from rhlf.runtime.demo import VALLEY, format_report, paper_experiments, run_demo, scenario_experiment
from rhlf.runtime.signals import exit_status, signal_of, stop_signals

from .common import output_folder, seconds
from .exits import UsageError
from .rhlf_recording import require_record_extra


def register(subparsers) -> None:
    """Add the ``demo`` subcommand."""
    p = subparsers.add_parser(
        "demo", help="run the paper's three formation experiments on emulated robots",
        description="Start an emulated AmigoBot leader and two emulated P3-DX followers, each on its own emulated "
                    "serial link through the ARCOS protocol, with the emulated ceiling camera, the pose estimators, "
                    "the team bus and the group server, and run the paper's experiments in virtual time: "
                    "A (collateral -> sequential, constant gains), B (the same with receding-horizon gains), "
                    "C (formation backwards with receding-horizon gains). Prints a summary table and writes "
                    "per-run CSV logs, summary.json and PNG figures to --out.")
    p.add_argument("--gains", choices=("paper", "fast"), default="paper",
                   help="receding-horizon mode of experiments B and C: 'paper' (Section 2.4 as printed, default) "
                        "or 'fast' (this project's design, rhlf simulate's default); the demo reproduces the paper, "
                        "so it defaults to the paper's")
    p.add_argument("--out", default="rhlf-demo", metavar="DIR", help="output folder (default: ./rhlf-demo)")
    p.add_argument("--only", default="ABC", metavar="KEYS",
                   help="run only these experiments, e.g. --only AC (default ABC); D, six robots through a valley "
                        "with walls, sonar and obstacle avoidance, runs only when named: --only ABCD or --only D")
    p.add_argument("--duration", type=seconds, default=None, metavar="S",
                   help="shorten every run to S seconds of schedule time (default: the scenarios' own)")
    p.add_argument("--camera", choices=("emulated", "vision"), default="emulated",
                   help="emulated (default): the emulated camera's noisy true poses; vision: synthetic ceiling-camera "
                        "images of the emulated world through the marker detector (needs the vision extra; renders "
                        "in real computing time, so slower)")
    p.add_argument("--record-frames", type=float, default=0.0, metavar="HZ",
                   help="with --camera vision: also record the cameras' frames in the recording, HZ per camera "
                        "(JPEG, foxglove.CompressedImage on /camera/ID/image; default: none)")
    p.add_argument("--scenario", default=None, metavar="FILE",
                   help="run this scenario file (any number of robots, its profiles and walls) with --gains instead "
                        "of the paper's experiments")
    p.add_argument("--ros2", action="store_true",
                   help="the recording also carries ROS 2 encodings (nav_msgs/Odometry, geometry_msgs/Twist, "
                        "sensor_msgs/Range) for ros2 bag and PlotJuggler (docs/recording.md)")
    p.add_argument("--no-plots", action="store_true", help="do not draw figures")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.add_argument("-v", "--verbose", action="store_true", help="log what the agents and the server do")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Handler of ``rhlf demo``."""
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    if args.ros2:
        require_record_extra()
        recorder.options.ros2 = True
    keys = "".join(k for k in args.only.upper() if k in "ABCD")
    if not keys:
        raise UsageError(f"--only {args.only!r}: give some of A, B, C, D")
    if args.record_frames:
        if not args.record_frames > 0 or args.camera != "vision":
            raise UsageError(f"--record-frames {args.record_frames:g}: needs a rate > 0 Hz and --camera vision "
                             "(the emulated camera makes no images)")
        require_record_extra()
    if args.camera == "vision":
        try:
            import cv2  # noqa: F401
        except ImportError:
            raise UsageError("--camera vision needs OpenCV 5: pip install -e '.[vision]'") from None
    experiments = None
    if args.scenario is not None:
        try:
            experiments = [scenario_experiment(args.scenario, args.gains)]
        except FileNotFoundError as exc:
            raise UsageError(f"--scenario: {exc}") from None
    out = output_folder(args.out, "--out")
    chosen = experiments or [e for e in paper_experiments(args.gains) + [VALLEY] if e.key in keys]
    names = ", ".join(f"{e.key} ({e.scenario}, {e.gains})" for e in chosen)
    print(f"rhlf demo: experiments {names}, {args.camera} camera; output in {out}", file=sys.stderr)
    t0 = time.perf_counter()
    results = []
    with stop_signals() as watch:
        try:
            results = run_demo(out, args.gains, args.duration, keys, plots=not args.no_plots,
                               stream=None if args.quiet else sys.stderr, camera=args.camera, experiments=experiments,
                               record_frames_hz=args.record_frames)
        except KeyboardInterrupt as exc:    # SIGINT, SIGTERM, SIGHUP, SIGQUIT: the robots are stopped by now
            signum = watch.signum or signal_of(exc)
            print(f"\nrhlf demo: stopped by {Signals(signum).name}; every robot stopped; logs so far are in {out}",
                  file=sys.stderr)
            return exit_status(signum)
    print(format_report(results, out, time.perf_counter() - t0))
    return 0
