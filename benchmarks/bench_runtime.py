"""Runtime benchmark: SIP-to-command latency of the agents, and the wall time of ``rhlf demo``.

1. Latency, three emulated robots in **real time** (the emulator's own thread, a 100 ms SIP cycle, the clients'
   reader and keeper threads, three agents, the in-process team bus, the group server with the emulated camera,
   all in one Python process as on a single onboard PC): for every cycle of every follower, the wall time from
   the client handing the SIP to the agent (its SIP listener, called by the reader thread right after parsing)
   to the command's bytes written to the port (``set_velocity`` returned), through the estimator, the formation
   geometry, the controller and the gain decision. Reported as p50/p99/max per gain mode. Goal: p99 <= 2 ms.
2. Wall time of the whole demo (A, B, C) in virtual lock-step, with ``--gains paper`` and ``--gains fast``.
   Goal: <= 90 s.

Run: ``python benchmarks/bench_runtime.py [--seconds 30] [--skip-demo]``.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from rhlf.runtime.config import lab_config_from_dict
from rhlf.runtime.demo import run_demo
from rhlf.runtime.lab import run_lab
from rhlf.runtime.runlog import read_run_csv


def latency(gains: str, seconds: float, out: Path) -> dict:
    cfg = lab_config_from_dict({
        "team": {"name": f"bench-{gains}", "clock": "real"},
        "scenario": {"file": "switch", "gains": gains},
        "camera": {"source": "emulated"},
        "bus": {"backend": "inprocess"},
        "robots": {"R1": {"port": f"emu://bench-{gains}-R1", "profile": "amigo-sh"},
                   "R2": {"port": f"emu://bench-{gains}-R2"}, "R3": {"port": f"emu://bench-{gains}-R3"}},
    })
    result = run_lab(cfg, "all", out_dir=out / gains, duration_s=seconds)
    tracks = read_run_csv(result.log_path)
    lat = np.concatenate([tracks[f]["latency_s"][tracks[f]["state"] == "running"] for f in ("R2", "R3")])
    lat = lat[np.isfinite(lat)] * 1e3
    return {"gains": gains, "n": int(lat.size), "p50_ms": float(np.percentile(lat, 50)),
            "p99_ms": float(np.percentile(lat, 99)), "max_ms": float(lat.max())}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="real-time run length per gain mode (s)")
    ap.add_argument("--skip-demo", action="store_true", help="only the latency")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        print(f"SIP -> command latency, followers R2 and R3, {args.seconds:g} s real time, three robots:")
        for gains in ("constant", "paper", "fast"):
            r = latency(gains, args.seconds, out)
            ok = "met" if r["p99_ms"] <= 2.0 else "NOT met"
            print(f"  {gains:<9} n={r['n']:5d}  p50 {r['p50_ms']:.3f} ms  p99 {r['p99_ms']:.3f} ms  "
                  f"max {r['max_ms']:.3f} ms   (goal p99 <= 2 ms: {ok})")
        if not args.skip_demo:
            for mode in ("paper", "fast"):
                t0 = time.perf_counter()
                results = run_demo(out / f"demo-{mode}", mode, plots=True)
                wall = time.perf_counter() - t0
                per = ", ".join(f"{r.experiment.key} {r.wall_s:.1f} s" for r in results)
                print(f"rhlf demo --gains {mode}: {wall:.1f} s wall with figures ({per}); goal <= 90 s: "
                      f"{'met' if wall <= 90 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
