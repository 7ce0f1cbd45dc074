"""The ``rhlf`` program: formation control tools, one subcommand per module.

To add a subcommand, write a module in this package with ``register(subparsers)`` (which adds its parser
and sets ``func=handler``, a function taking the parsed args and returning an exit code) and add its
name to :data:`SUBCOMMANDS` below: one line. A handler may raise the expected failures of
:mod:`aria_tools.exits` (``UsageError``, ``ValueError``, ``OSError``, ``RuntimeFailure``): they end the program
with one line ``rhlf COMMAND: error: ...`` and status 2 or 1. Signals are the handlers' own business
(:func:`aria_tools.exits.run_main` with ``signals=()`` here).
"""
from __future__ import annotations

import argparse
import importlib
import sys

from .exits import ArgumentParser, add_version, run_main

#: Modules (in package ``aria_tools``) that each register one subcommand.
SUBCOMMANDS = (
    "rhlf_simulate",
    "rhlf_demo",
    "rhlf_run",
    "rhlf_reset",
    "rhlf_camera",
    "rhlf_calibrate",
    "rhlf_plot",
    "rhlf_export",
    "rhlf_collect",
    "rhlf_view",
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every registered subcommand."""
    parser = ArgumentParser(prog="rhlf", description="Receding-horizon leader-follower formation control")
    add_version(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in SUBCOMMANDS:
        importlib.import_module(f"{__package__ or 'aria_tools'}.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``rhlf`` console script."""
    args = build_parser().parse_args(argv)
    return run_main(f"rhlf {args.command}", lambda: args.func(args), signals=())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
