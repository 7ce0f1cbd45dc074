"""``rhlf view CONFIG``: watch a run live in Foxglove or Lichtblick (the Foxglove WebSocket protocol), fed from the
team bus."""
from __future__ import annotations

import argparse
import sys
import threading
import time

from .common import seconds
from .exits import EXIT_USAGE, RuntimeFailure, UsageError, fail
from .rhlf_recording import require_record_extra


def register(subparsers) -> None:
    """Add the ``view`` subcommand."""
    p = subparsers.add_parser(
        "view", help="serve a running team live over the Foxglove WebSocket protocol",
        description="Join the configuration's team bus as one more listener (the group server and the agents do "
                    "nothing for it) and serve the robots' poses, estimates, scene, states, camera fixes, clock "
                    "offsets and every bus message over the Foxglove WebSocket protocol, for Foxglove or "
                    "Lichtblick (open ws://HOST:PORT). See docs/recording.md.")
    p.add_argument("config", help="the lab configuration (TOML) of the run (its bus.backend must be zenoh)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to serve on (default 127.0.0.1, this machine only; the protocol has no "
                        "authentication: another address only on a trusted network)")
    p.add_argument("--port", type=int, default=8765, help="port (default 8765; 0: any free port)")
    p.add_argument("--duration", type=seconds, default=None, metavar="S", help="stop after S seconds (default: "
                                                                             "until Ctrl-C)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Handler of ``rhlf view``."""
    require_record_extra()
    try:
        import foxglove  # noqa: F401
    except ImportError:
        raise UsageError("rhlf view needs foxglove-sdk: pip install 'aria-link-rhlf[record]'") from None
    from rhlf.recording.live import LiveView
    from rhlf.runtime.config import ConfigError, load_lab_config
    from rhlf.runtime.messages import Codec
    from rhlf.runtime.signals import signal_of, stop_signals
    try:
        cfg = load_lab_config(args.config)
    except ConfigError as exc:
        where = "" if exc.field == str(args.config) else f"invalid configuration {args.config}: "
        return fail("rhlf view", f"{where}{exc}", EXIT_USAGE)
    if cfg.bus.backend != "zenoh":
        raise UsageError(f"{args.config}: bus.backend is {cfg.bus.backend!r}: a viewer in another process needs "
                         "the Zenoh bus (bus.backend = \"zenoh\")")
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port must be 0..65535, got {args.port}")
    if not _loopback(args.host):
        print(f"rhlf view: warning: serving on {args.host}, beyond this machine, without authentication",
              file=sys.stderr)
    from rhlf.runtime.zenoh_bus import ZenohBus
    bus = ZenohBus(cfg.bus.agent, cfg.prefix, Codec(cfg.bus.team_key))
    try:
        view = LiveView(bus, args.host, args.port,
                        announce=tuple(f"/bus/{kind}/{cfg.server_id}" for kind in ("command", "formation")))
    except (RuntimeError, OSError) as exc:
        bus.close()
        raise RuntimeFailure(f"cannot serve on {args.host}:{args.port}: {exc}") from exc
    print(f"rhlf view: team {cfg.name!r} live on ws://{args.host}:{view.port} (open it in Foxglove or Lichtblick)",
          file=sys.stderr, flush=True)
    stop = threading.Event()
    end = None if args.duration is None else time.monotonic() + args.duration
    code = 0
    with stop_signals():
        try:
            while not stop.wait(0.2):
                if end is not None and time.monotonic() >= end:
                    break
        except KeyboardInterrupt as exc:
            code = 128 + signal_of(exc)
        finally:
            view.close()
            bus.close()
    print(f"rhlf view: stopped after {view.messages} messages on {len(view.topics)} channels", file=sys.stderr)
    return 0 if code in (0, 130, 143) else code



def _loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 or localhost (the configuration's own test of an endpoint)."""
    from rhlf.runtime.config import is_loopback_endpoint
    return is_loopback_endpoint(f"tcp/[{host}]:0" if ":" in host else f"tcp/{host}:0")
