"""Telemetry benchmark: the team-bus bytes per second each robot's ``telemetry`` messages add (the control row
and the decoded SIP every cycle, and each camera fix's verdict), beside its postures and plans.

An emulated team (one process, in-process bus, virtual clock; the built-in scenario ``switch``: three robots,
the camera on) runs for ``--seconds`` of team time; an observer endpoint hears every message and weighs each
as the bus carries it (the encoded JSON; unsigned, a team key adds its 64-character signature and 9 bytes).
Per robot and kind: message size median and p99 over every message, and bytes per second of team time. Also
the time a cycle spends building its telemetry body (in the control cycle, after the command is sent) and the
writer thread encoding it, median and p99 over every sample, on a representative follower's SIP and row.

Run: ``python benchmarks/bench_telemetry.py [--seconds 30] [--scenario switch]``.
"""
from __future__ import annotations

import argparse
import time
from collections import defaultdict
from types import SimpleNamespace

import numpy as np

from rhlf.formation.scenario import load_scenario
from rhlf.runtime.bus import InProcessBus
from rhlf.runtime.emulated import EmulatedTeam, TeamSettings
from rhlf.runtime.messages import Codec, Message, telemetry_control, telemetry_sip

KINDS = ("telemetry", "posture", "plan")
#: What is weighed: a cycle's telemetry, a fix verdict's, a posture, a plan.
LABELS = ("telemetry cycle", "telemetry fix", "posture", "plan")


def _label(m) -> str:
    return m.kind if m.kind != "telemetry" else "telemetry fix" if "fix" in m.body else "telemetry cycle"



def measure(scenario: str, seconds: float) -> dict[str, dict[str, dict[str, float]]]:
    """{robot: {kind: {"n", "median_B", "p99_B", "B_per_s"}}} over ``seconds`` of team time."""
    codec = Codec()
    sizes: dict[tuple[str, str], list[int]] = defaultdict(list)
    with EmulatedTeam(load_scenario(scenario), TeamSettings(gains="constant")) as team:
        observer = InProcessBus(team.hub)
        observer.subscribe(None, lambda m: m.kind in KINDS and sizes[m.sender, _label(m)].append(len(codec.encode(m))))
        t0 = team.clock.now()
        team.run(seconds)
        for agent in team.agents.values():
            agent.drain_outbox(5.0)
        span = team.clock.now() - t0
        robots = list(team.agents)
    out: dict[str, dict[str, dict[str, float]]] = {}
    for r in robots:
        out[r] = {}
        for k in LABELS:
            s = np.asarray(sizes.get((r, k), []), dtype=float)
            out[r][k] = {"n": float(s.size), "median_B": float(np.median(s)) if s.size else 0.0,
                         "p99_B": float(np.percentile(s, 99)) if s.size else 0.0,
                         "B_per_s": float(s.sum() / span) if span > 0 else 0.0}
    return out


def cost(samples: int = 5000) -> dict[str, tuple[float, float]]:
    """{"build", "encode"}: (median, p99) µs per message over ``samples`` samples each."""
    sip = SimpleNamespace(t=5.0, pose=(1.2345678, -0.5, 0.25), v=0.3, w=-0.1, left_wheel=0.31, right_wheel=0.29,
                          battery=12.7, stalled=False, motors_enabled=True, estop=False,
                          sonar=tuple(0.5 + 0.25 * i for i in range(16)))
    row = {k: 0.123456789 * (i + 1) for i, k in enumerate(
        ("t", "x", "y", "theta", "e_x", "e_y", "e_theta", "k_x", "k_theta", "k_y", "x_d", "y_d", "theta_d", "v_d",
         "w_d", "decision_time_s", "latency_s"))}
    codec, out = Codec(), {}
    build = lambda: {"robot": "R2", "control": telemetry_control("follower", "running", "", 0.3, -0.1, 0.31, -0.09,  # noqa: E731
                                                                 row), "sip": telemetry_sip(sip)}
    msg = Message("telemetry", "R2", 1, 5.0, build())
    for name, f in (("build", build), ("encode", lambda: codec.encode(msg))):
        t = np.empty(samples)
        for i in range(samples):
            t0 = time.perf_counter()
            f()
            t[i] = time.perf_counter() - t0
        out[name] = (float(np.median(t)) * 1e6, float(np.percentile(t, 99)) * 1e6)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="team time to run (s)")
    ap.add_argument("--scenario", default="switch", help="a built-in scenario or a TOML path")
    a = ap.parse_args()
    res = measure(a.scenario, a.seconds)
    print(f"{a.scenario}, {a.seconds:g} s of team time (unsigned JSON; a team key adds 73 B per message)")
    for robot, kinds in res.items():
        parts = [f"{k} {v['n']:.0f} msgs, {v['median_B']:.0f} B median / {v['p99_B']:.0f} B p99, "
                 f"{v['B_per_s'] / 1000:.2f} kB/s" for k, v in kinds.items() if v["n"]]
        print(f"  {robot}: " + "; ".join(parts))
    for name, (med, p99) in cost().items():
        print(f"  {name} one cycle's telemetry: {med:.0f} µs median, {p99:.0f} µs p99")


if __name__ == "__main__":
    main()
