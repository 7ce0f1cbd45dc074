"""Runtime benchmark: SIP-to-command latency of the agents, and the wall time of ``rhlf demo``.

1. Latency, three emulated robots in **real time** (the emulator's own thread, a 100 ms SIP cycle, the clients'
   reader and keeper threads, three agents, the in-process team bus, the group server with the emulated camera,
   all in one Python process as on a single onboard PC): for every cycle of every follower, the wall time from
   the serial read that returned the SIP's last byte (``RobotState.read_monotonic``) to the command's bytes
   written to the port (``set_velocity`` returned), through parsing, the hand-over to the agent's control
   thread, the estimator, the formation geometry, the controller and the gain decision. Reported as
   p50/p99/max over every such cycle, per gain mode. Goal: p99 <= 2 ms.
   The robots' SIP cycles are spread over the period, as real robots' are (switched on at different times);
   then, as the worst case for one process, aligned (all three SIPs at once, so the agents contend for the GIL).
   Also in **the lab layout** (:mod:`lab_layout`): the robots on the TCP emulator (``aria-emulator --tcp``, its
   own process) and one process per role (``rhlf run --role server`` and ``--role agent --robot R1/R2/R3``)
   over Zenoh on loopback, as on three onboard PCs and a workstation, except that here they share two cores.
2. Wall time of the whole demo (A, B, C) in virtual lock-step, with ``--gains paper`` and ``--gains fast``.
   Goal: <= 90 s.

Run: ``python benchmarks/bench_runtime.py [--seconds 30] [--skip-demo] [--skip-aligned] [--gains constant,paper,fast]``.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from lab_layout import Robot, run_lab_layout  # noqa: E402

from rhlf.runtime.config import lab_config_from_dict
from rhlf.runtime.demo import run_demo
from rhlf.runtime.lab import run_lab
from rhlf.runtime.runlog import read_run_csv


#: The agents' server timeout in these runs (s): on the shared machine the server's loop was seen to stall for
#: more than the default 0.5 s, which holds the team until an operator's resume; the latency needs no hold.
SERVER_TIMEOUT_S = 2.0


def latency(gains: str, seconds: float, out: Path, sip_phases: str = "spread") -> dict:
    tag = f"{gains}-{sip_phases}"
    cfg = lab_config_from_dict({
        "team": {"name": f"bench-{tag}", "clock": "real", "server_timeout_s": SERVER_TIMEOUT_S},
        "scenario": {"file": "switch", "gains": gains},
        "camera": {"source": "emulated"},
        "bus": {"backend": "inprocess"},
        "robots": {"R1": {"port": f"emu://bench-{tag}-R1", "profile": "amigo-sh"},
                   "R2": {"port": f"emu://bench-{tag}-R2"}, "R3": {"port": f"emu://bench-{tag}-R3"}},
        "emulator": {"sip_phases": sip_phases},
    })
    stop = threading.Event()
    give_up = threading.Timer(3 * seconds + 60.0, stop.set)   # a team held (see SERVER_TIMEOUT_S) ends anyway
    give_up.start()
    try:
        result = run_lab(cfg, "all", out_dir=out / tag, duration_s=seconds, stop=stop)
    finally:
        give_up.cancel()
    return _stats(gains, [read_run_csv(result.log_path)[f] for f in ("R2", "R3")])


def _stats(gains: str, tracks) -> dict:
    run = [tr["state"] == "running" for tr in tracks]
    return _summary(gains, [tr["latency_s"][ok] for tr, ok in zip(tracks, run)],
                    [tr["decision_time_s"][ok] for tr, ok in zip(tracks, run)])


def _summary(gains: str, latencies: list[np.ndarray], decisions: list[np.ndarray]) -> dict:
    """p50 / p99 / max (ms) over every sample of every follower."""
    lat, dec = np.concatenate(latencies), np.concatenate(decisions)
    lat, dec = lat[np.isfinite(lat)] * 1e3, dec[np.isfinite(dec)] * 1e3
    return {"gains": gains, "n": int(lat.size), "p50_ms": float(np.percentile(lat, 50)),
            "p99_ms": float(np.percentile(lat, 99)), "max_ms": float(lat.max()),
            "decision_p50_ms": float(np.percentile(dec, 50)), "decision_p99_ms": float(np.percentile(dec, 99))}


def _line(r: dict) -> str:
    ok = "met" if r["p99_ms"] <= 2.0 else "NOT met"
    return (f"  {r['gains']:<9} n={r['n']:5d}  p50 {r['p50_ms']:.3f} ms  p99 {r['p99_ms']:.3f} ms  max {r['max_ms']:.3f} ms"
            f"  (of which gain decision p50 {r['decision_p50_ms']:.3f} / p99 {r['decision_p99_ms']:.3f} ms)"
            f"  goal p99 <= 2 ms: {ok}")


def latency_lab_layout(gains: str, seconds: float, out: Path) -> dict:
    """The same figure with one process per robot and the server (see the module docstring)."""
    robots = [Robot("amigo-sh", "R1", (0.5, 1.5, 0.0)), Robot("p3dx-sh", "R2", (0.0, 2.5, -1.5707963)),
              Robot("p3dx-sh", "R3", (0.5, 0.0, 1.5707963))]
    run = run_lab_layout("switch", robots, gains, seconds, out / f"lab-{gains}", server_timeout_s=SERVER_TIMEOUT_S)
    return _summary(gains, [run.latency_s[f] for f in ("R2", "R3")], [run.decision_s[f] for f in ("R2", "R3")])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="real-time run length per gain mode (s)")
    ap.add_argument("--skip-demo", action="store_true", help="only the latency")
    ap.add_argument("--gains", default="constant,paper,fast", help="gain modes, comma-separated")
    ap.add_argument("--skip-aligned", action="store_true", help="not the aligned-SIP worst case")
    args = ap.parse_args(argv)
    modes = args.gains.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        print(f"SIP (last byte read) -> command written, followers R2 and R3, {args.seconds:g} s real time, three robots in one "
              "process, SIP cycles spread over the period as real robots' are:")
        for gains in modes:
            print(_line(latency(gains, args.seconds, out)), flush=True)
        if not args.skip_aligned:
            print("the same with every robot's SIP at the same instant (the worst case for one process):")
            for gains in (m for m in modes if m != "constant"):
                print(_line(latency(gains, args.seconds, out, "aligned")), flush=True)
        print("the same, lab layout (TCP emulator, server and one agent per robot in their own processes, Zenoh):")
        for gains in modes:
            print(_line(latency_lab_layout(gains, args.seconds, out)), flush=True)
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
