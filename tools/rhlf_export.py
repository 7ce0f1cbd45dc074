"""``rhlf export RECORDING --csv|--mat``: a recording's tracking errors, poses, gains and commands as CSV or MATLAB."""
from __future__ import annotations

import argparse
from pathlib import Path

from .rhlf_recording import reading, recording_path, require_record_extra


def register(subparsers) -> None:
    """Add the ``export`` subcommand."""
    p = subparsers.add_parser("export", help="write a recording's errors, poses, gains and commands as CSV or MATLAB",
                              description="Write the run-log rows of a recording (every robot's control cycles "
                                          "after the start: poses, commands, tracking errors, gains, desired "
                                          "postures; SI units) as a CSV run log or a MATLAB .mat file (one struct "
                                          "per robot, and the run's metadata as struct 'run').")
    p.add_argument("recording", help="an .mcap recording")
    fmt = p.add_mutually_exclusive_group(required=True)
    fmt.add_argument("--csv", action="store_true", help="a CSV run log (the columns of rhlf run's logs)")
    fmt.add_argument("--mat", action="store_true", help="a MATLAB file (scipy.io.savemat)")
    p.add_argument("--out", default=None, metavar="FILE", help="the file to write (default: the recording's name "
                                                               "with .csv or .mat)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Handler of ``rhlf export``."""
    require_record_extra()
    from rhlf.recording.export import export_csv, export_mat
    path = recording_path(args.recording)
    out = Path(args.out) if args.out else path.with_suffix(".csv" if args.csv else ".mat")
    written = reading(lambda: (export_csv if args.csv else export_mat)(path, out))
    print(f"rhlf export: wrote {written}")
    return 0
