"""``rhlf collect CONFIG``: gather a run's recordings from the lab's machines and merge them into one file."""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from .exits import EXIT_USAGE, fail
from .rhlf_recording import reading, require_record_extra


def register(subparsers) -> None:
    """Add the ``collect`` subcommand."""
    p = subparsers.add_parser(
        "collect", help="gather a run's recordings from the lab's machines and merge them by team time",
        description="Fetch the MCAP recordings a lab run left (the group server's and each agent's, in the log "
                    "folder; from robots.NAME.host with scp when the configuration names one), or the files and "
                    "folders given with --from (PATH or HOST:PATH), and merge them into one file ordered by team "
                    "time.")
    p.add_argument("config", help="the lab configuration (TOML) of the run")
    p.add_argument("--from", dest="sources", action="append", default=None, metavar="PATH|HOST:PATH",
                   help="a recording or a folder of recordings (repeatable; default: where the configuration's "
                        "processes write theirs)")
    p.add_argument("--logs", default=None, metavar="DIR",
                   help="the run's log folder on every machine (default: team.log_dir, else ./rhlf-run)")
    p.add_argument("--out", default=None, metavar="FILE",
                   help="the merged file (default: TEAM_collected.mcap in the log folder)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Handler of ``rhlf collect``."""
    require_record_extra()
    from rhlf.recording.merge import fetch, merge, parse_source, sources_from_config
    from rhlf.runtime.config import ConfigError, load_lab_config
    from rhlf.runtime.lab import log_folder
    try:
        cfg = load_lab_config(args.config)
    except ConfigError as exc:
        where = "" if exc.field == str(args.config) else f"invalid configuration {args.config}: "
        return fail("rhlf collect", f"{where}{exc}", EXIT_USAGE)
    logs = log_folder(cfg, args.logs)
    sources = [parse_source(s) for s in args.sources] if args.sources else sources_from_config(cfg, logs)
    out = Path(args.out) if args.out else logs / f"{cfg.name}_collected.mcap"
    with tempfile.TemporaryDirectory(prefix="rhlf-collect-") as tmp:
        files = reading(lambda: fetch(sources, tmp))
        for s in sources:
            print(f"rhlf collect: {s}", file=sys.stderr)
        result = reading(lambda: merge(files, out))
    print(f"rhlf collect: {result.messages} messages from {len(files)} recordings in {result.path}"
          + (f" ({result.duplicates} received twice, kept once)" if result.duplicates else ""))
    return 0
