"""Scale benchmark: the lab layout (TCP emulator, group server and one agent process per robot, Zenoh on
loopback; :mod:`lab_layout`) with 3, 6 and 12 robots in a column (each follower 1 m behind the one before: one
SBOS leader each), the leader at 0.1 m/s, ``constant`` gains (the figure is the team's plumbing, not the gain
decision).

Per run: each follower's SIP -> command latency (wall time, from the serial read that returned the SIP's last
byte to the command written), p50 / p99 over every running cycle; the CPU time each agent and the server
used per second of wall time while every robot ran (the share of one core; process CPU time, all threads);
the messages and bytes per second each agent's team-bus endpoint received. Goals: a follower's CPU and bytes
received flat within 10 % from 3 to 12 robots (the server's may grow linearly); follower p99 <= 2 ms at 12.

Every process shares the machine's cores (here 2, with whatever else runs): the load average is printed with
each run, and CPU shares are the processes' own CPU time, not wall time.

``--walls`` runs the column in a corridor 1.2 m wide: every agent then runs the safety layer, and hears of the
teammates its sonar can reach (within 5.5 m) from the server's ``neighbours`` messages; what a follower
receives is then bounded by how many robots fit within that distance, not by the team.

Run: ``python benchmarks/bench_scale.py [--seconds 40] [--sizes 3,6,12] [--walls]``.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from lab_layout import LabRun, Robot, run_lab_layout  # noqa: E402


def corridor_walls(n: int, seconds: float) -> list[tuple[float, float, float, float]]:
    """The two walls (m) of a corridor 1.2 m wide along the column of ``n`` robots for its whole run."""
    x0, x1 = -float(n + 1), 0.1 * (seconds + 30.0) + 2.0
    return [(x0, 0.6, x1, 0.6), (x0, -0.6, x1, -0.6)]


def column_scenario(n: int, seconds: float, folder: Path, walls: bool = False) -> tuple[Path, list[Robot]]:
    """A scenario TOML of ``n`` robots in a column 1 m apart (with ``walls``, in a corridor 1.2 m wide: every
    agent runs the safety layer and the server sends it its ``neighbours``), and the robots at its initial poses."""
    robots = [Robot("amigo-sh" if k == 1 else "p3dx-sh", f"R{k}", (-(k - 1) * 1.0, 0.0, 0.0)) for k in range(1, n + 1)]
    poses = "".join(f"{r.name} = {{ x = {r.pose[0]}, y = 0.0, theta_deg = 0.0 }}\n" for r in robots)
    relations = "".join(f'R{k} = {{ kind = "sbos", leader = "R{k - 1}", l = 1.0, psi_deg = 180.0 }}\n'
                        for k in range(2, n + 1))
    path = folder / f"column{n}.toml"
    corridor = f"walls = {[list(w) for w in corridor_walls(n, seconds)]}\n" if walls else ""
    path.write_text(f'name = "column{n}"\ndescription = "{n} robots in a column"\ndt = 0.1\n'
                    f'duration = {seconds + 30.0}\nbearing = "leader"\ngroup_leader = "R1"\n{corridor}[robots]\n{poses}'
                    f'[[leader]]\nt0 = 0.0\nt1 = {seconds + 30.0}\nv = 0.1\nw = 0.0\n'
                    f'[formations.column]\n{relations}[[schedule]]\nt = 0.0\nformation = "column"\n')
    return path, robots


def summary(n: int, run: LabRun) -> dict:
    followers = [f"R{k}" for k in range(2, n + 1)]
    lat = np.concatenate([run.latency_s[f] for f in followers]) * 1e3
    per_p99 = [float(np.percentile(run.latency_s[f], 99)) * 1e3 for f in followers]
    cpu = [run.cpu_share[f] for f in followers]
    rx = [run.bus[f] for f in followers if f in run.bus]
    return {"n": n, "samples": int(lat.size), "p50_ms": float(np.percentile(lat, 50)),
            "p99_ms": float(np.percentile(lat, 99)), "worst_follower_p99_ms": max(per_p99),
            "cpu_follower": float(np.mean(cpu)), "cpu_follower_max": max(cpu), "cpu_leader": run.cpu_share["R1"],
            "cpu_server": run.cpu_share["server"], "cpu_emulator": run.cpu_share["emulator"],
            "msgs_follower": float(np.mean([m for m, _ in rx])) if rx else float("nan"),
            "bytes_follower": float(np.mean([b for _, b in rx])) if rx else float("nan"),
            "bytes_follower_max": max(b for _, b in rx) if rx else float("nan"),
            "msgs_server": run.bus.get("server", (float("nan"),) * 2)[0],
            "bytes_server": run.bus.get("server", (float("nan"),) * 2)[1], "load": run.load, "window_s": run.window_s}


def _print(r: dict) -> None:
    print(f"{r['n']:2d} robots: followers' SIP -> command p50 {r['p50_ms']:.3f} / p99 {r['p99_ms']:.3f} ms "
          f"(worst follower's p99 {r['worst_follower_p99_ms']:.3f} ms, {r['samples']} cycles); "
          f"CPU per follower {100 * r['cpu_follower']:.2f} % (max {100 * r['cpu_follower_max']:.2f} %), "
          f"leader {100 * r['cpu_leader']:.2f} %, server {100 * r['cpu_server']:.2f} %, "
          f"emulator {100 * r['cpu_emulator']:.2f} %; received per follower {r['msgs_follower']:.1f} msg/s, "
          f"{r['bytes_follower']:.0f} B/s (max {r['bytes_follower_max']:.0f}); server {r['msgs_server']:.1f} msg/s, "
          f"{r['bytes_server']:.0f} B/s; load {r['load'][0]:.1f}, window {r['window_s']:.1f} s", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=40.0, help="schedule time per run (s)")
    ap.add_argument("--sizes", default="3,6,12", help="team sizes, comma-separated")
    ap.add_argument("--walls", action="store_true", help="the column in a corridor (the safety layer runs)")
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",")]
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in sizes:
            folder = Path(tmp) / f"n{n}"
            folder.mkdir()
            scenario, robots = column_scenario(n, args.seconds, folder, args.walls)
            walls = corridor_walls(n, args.seconds) if args.walls else []
            results.append(summary(n, run_lab_layout(str(scenario), robots, "constant", args.seconds, folder,
                                                     walls=walls)))
            _print(results[-1])
    first, last = results[0], results[-1]
    for key, what in (("cpu_follower", "CPU per follower"), ("bytes_follower", "bytes received per follower")):
        ratio = last[key] / first[key]
        print(f"{what}: {last['n']} robots / {first['n']} robots = {ratio:.3f} "
              f"(goal within 10 %: {'met' if abs(ratio - 1) <= 0.10 else 'NOT met'})")
    print(f"follower p99 at {last['n']} robots: {last['p99_ms']:.3f} ms (goal <= 2 ms: "
          f"{'met' if last['p99_ms'] <= 2.0 else 'NOT met'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
