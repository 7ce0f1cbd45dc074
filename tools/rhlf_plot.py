"""``rhlf plot RECORDING``: the paper's figures from any recording, drawn by the code of ``rhlf demo``."""
from __future__ import annotations

import argparse
from pathlib import Path

from .common import output_folder
from .exits import UsageError
from .rhlf_recording import reading, recording_path, require_record_extra


def register(subparsers) -> None:
    """Add the ``plot`` subcommand."""
    p = subparsers.add_parser("plot", help="draw the paper's figures from a recording (MCAP)",
                              description="Draw the errors, relations, gains and trajectories figures (PNG) of a "
                                          "recorded run, real or emulated, with the same code as rhlf demo.")
    p.add_argument("recording", help="an .mcap recording (rhlf demo, rhlf run, rhlf simulate --record, rhlf collect)")
    p.add_argument("--out", default=None, metavar="DIR", help="folder for the figures (default: beside the recording)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Handler of ``rhlf plot``."""
    require_record_extra()
    from rhlf.recording.export import plot_recording
    from rhlf.runtime.plots import PLOT_HINT, plotting_available
    if not plotting_available():
        raise UsageError(PLOT_HINT)
    path = recording_path(args.recording)
    out = output_folder(args.out or path.parent, "--out")
    figures = reading(lambda: plot_recording(path, out))
    print(f"rhlf plot: {len(figures)} figures in {Path(out).resolve()}: {', '.join(f.name for f in figures)}")
    return 0
