"""Recording benchmarks: what a recording costs a control cycle, and how many bytes a run records.

A three-robot team (scenario ``switch``, the demo's robots, emulated links and camera, lock-step in virtual
time) runs the whole scenario with its MCAP recording. Measured, over every call:

* the recording's work in the control thread: the agent's observer call (``RunRecording.cycle``) after each
  cycle and the link capture of that cycle's bytes (``LinkTap.rx``/``tx``), per robot cycle, wall time and
  thread CPU time; against the whole control cycle (``RobotAgent._cycle``, the observer included) and against
  the control period (0.1 s);
* the writer thread's work (JSON and CDR encoding, MCAP chunks, zstd), per robot cycle (off the control path);
* the file's bytes per robot and second, extrapolated to a 10-minute three-robot run; with and without the
  ROS 2 channels. ``--scenario line`` runs a real 10-minute three-robot run instead (three robots in a column
  for 600 s of schedule time, lock-step in virtual time) and reports its bytes as measured.

With ``--viewer S``: the agents' SIP-to-command latency in the lab layout (robots on the TCP emulator, the group
server and each agent an ``rhlf run`` process on a loopback Zenoh bus, every process recording), for S seconds
of schedule time without and then with ``rhlf view`` attached and a WebSocket client subscribed to every
channel: p50 / p99 over every follower cycle of each run, from the agents' run logs.

    python benchmarks/bench_recording.py [--scenario switch|line] [--duration S] [--ros2] [--viewer S]
"""
from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from rhlf.formation.scenario import load_scenario
from rhlf.recording.meta import run_metadata
from rhlf.recording.tap import LinkTap, RunRecording
from rhlf.runtime.agent import RobotAgent
from rhlf.runtime.emulated import EmulatedTeam, TeamSettings

sys.path.insert(0, str(Path(__file__).resolve().parent))
from lab_setup import LabProcesses, column_scenario  # noqa: E402


class _Timed:
    """Accumulates wall and thread CPU time (s) of the calls it wraps."""

    def __init__(self) -> None:
        self.wall: list[float] = []
        self.cpu: list[float] = []

    def wrap(self, fn):
        def timed(*a, **k):
            w0, c0 = time.perf_counter(), time.thread_time()
            try:
                return fn(*a, **k)
            finally:
                self.cpu.append(time.thread_time() - c0)
                self.wall.append(time.perf_counter() - w0)
        return timed


HOOK, LINK, CYCLE, WRITER = _Timed(), _Timed(), _Timed(), _Timed()


class _TimedLink(LinkTap):
    rx = LINK.wrap(LinkTap.rx)
    tx = LINK.wrap(LinkTap.tx)


class _TimedRecording(RunRecording):
    cycle = HOOK.wrap(RunRecording.cycle)

    def link(self, robot):
        tap = self.links.get(robot)
        if tap is None:
            tap = self.links[robot] = _TimedLink(self.recorder, robot)
        return tap


def _pct(xs: list[float], q: float) -> float:
    return float(np.percentile(xs, q)) if xs else float("nan")


def _scenario(name: str, folder: Path):
    """``switch`` (the demo's), or ``line``: :data:`LAB_SCENARIO`, three robots in a column for 600 s."""
    if name == "switch":
        return load_scenario("switch"), "switch"
    path = folder / "line.toml"
    path.write_text(LAB_SCENARIO)
    return load_scenario(str(path)), str(path)


def run(duration: float | None, ros2: bool, folder: Path, scenario_name: str = "switch") -> dict:
    scenario, ref = _scenario(scenario_name, folder)
    d = scenario.duration if duration is None else duration
    path = folder / f"{scenario.name}{'_ros2' if ros2 else ''}.mcap"
    rec = _TimedRecording(path, lambda: 0.0, ros2, {"run": run_metadata("bench", ref, "paper", "leader",
                                                                        scenario.dt)})
    rec.recorder._queue.handle = WRITER.wrap(rec.recorder._queue.handle)
    original = RobotAgent._cycle
    RobotAgent._cycle = CYCLE.wrap(original)
    try:
        with EmulatedTeam(scenario, TeamSettings(gains="paper"), recording=rec) as team:
            wall0 = time.perf_counter()
            team.run(d)
            wall = time.perf_counter() - wall0
            cycles = sum(a.cycles for a in team.agents.values())
            robots = len(team.agents)
    finally:
        RobotAgent._cycle = original
    rec.close()
    size = path.stat().st_size
    return {"cycles": cycles, "robots": robots, "schedule_s": d, "wall_s": wall, "bytes": size,
            "dropped": rec.dropped, "messages": rec.recorder.messages}


#: Three robots in a column for 600 s, the leader turning gently (a 10-minute run; the lab layout's runs take
#: the first ``--viewer`` seconds).
LAB_SCENARIO = column_scenario([("R1", 2.0), ("R2", 1.0), ("R3", 0.0)], 600.0, 0.1, 0.02)


def _viewer_client(port: int, stop: threading.Event, received: dict) -> None:
    """A Foxglove WebSocket client subscribed to every channel ``rhlf view`` advertises, counting messages."""
    from websockets.sync.client import connect
    with connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        while not stop.is_set():
            try:
                data = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 - the viewer stopped at the run's end
                return
            if isinstance(data, str) and json.loads(data).get("op") == "advertise":
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                    {"id": c["id"], "channelId": c["id"]} for c in json.loads(data)["channels"]]}))
            elif isinstance(data, bytes):
                received["n"] += 1


def lab_latency(seconds: float, viewer: bool, folder: Path) -> dict:
    """The followers' latencies (s) of one lab-layout run, with or without a viewer and a client."""
    from aria_link.emulator import RobotSpec
    from rhlf.runtime.runlog import read_run_csv

    folder.mkdir(parents=True, exist_ok=True)
    lab = LabProcesses(folder, [RobotSpec("amigo-sh", name="R1", pose=(2.0, 0.0, 0.0)),
                                RobotSpec("p3dx-sh", name="R2", pose=(1.0, 0.0, 0.0)),
                                RobotSpec("p3dx-sh", name="R3", pose=(0.0, 0.0, 0.0))], LAB_SCENARIO, "bench",
                       "fast", folder / "logs")
    received = {"n": 0}
    stop = threading.Event()
    try:
        server = lab.start("run", str(lab.cfg), "--role", "server", "--duration", str(seconds))
        lab.wait(lambda: server.poll() is not None or lab.listening(), 120, "the server's bus listening")
        if viewer:
            v = lab.start("view", str(lab.cfg), "--port", "0")
            serving = re.compile(r"ws://127\.0\.0\.1:(\d+)")
            lab.wait(lambda: serving.search(lab.text(v)) or v.poll() is not None, 120, "the viewer serving")
            port = int(serving.search(lab.text(v)).group(1))
            threading.Thread(target=_viewer_client, args=(port, stop, received), daemon=True).start()
        agents = [lab.start("run", str(lab.cfg), "--role", "agent", "--robot", n, "--duration", str(seconds))
                  for n in ("R1", "R2", "R3")]
        for p in [server, *agents]:
            p.wait(seconds + 120)
    finally:
        stop.set()
        lab.close()
    lat = []
    for n in ("R2", "R3"):
        tr = read_run_csv(folder / "logs" / f"bench_{n}.csv")[n]
        ok = tr["state"] == "running"
        lat += [float(x) for x in tr["latency_s"][ok] if np.isfinite(x)]
    return {"latencies": lat, "client_messages": received["n"]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=None, help="schedule time (s; default the scenario's: "
                                                                 "switch 180 s, line 600 s)")
    p.add_argument("--scenario", choices=("switch", "line"), default="switch",
                   help="switch (default: the demo's three robots, formation switches) or line: three robots in a "
                        "column for 600 s, a 10-minute run whose bytes are measured, not extrapolated")
    p.add_argument("--ros2", action="store_true", help="with the ROS 2 channels too")
    p.add_argument("--viewer", type=float, default=None, metavar="S",
                   help="also the lab layout's latency without and with rhlf view (S s of schedule time each)")
    args = p.parse_args(argv)
    if args.viewer:
        with tempfile.TemporaryDirectory() as tmp:
            for viewer in (False, True):
                r = lab_latency(args.viewer, viewer, Path(tmp) / ("with" if viewer else "without"))
                lat = r["latencies"]
                print(f"lab layout, {'with' if viewer else 'without'} rhlf view: {len(lat)} follower cycles, latency "
                      f"p50 {1e3 * _pct(lat, 50):.2f} ms, p99 {1e3 * _pct(lat, 99):.2f} ms"
                      + (f"; the client received {r['client_messages']} messages" if viewer else ""))
    with tempfile.TemporaryDirectory() as tmp:
        r = run(args.duration, args.ros2, Path(tmp), args.scenario)
    n = r["cycles"]
    hook_per_cycle = (sum(HOOK.wall) + sum(LINK.wall)) / n
    hook_cpu_per_cycle = (sum(HOOK.cpu) + sum(LINK.cpu)) / n
    cyc_med = statistics.median(CYCLE.wall)
    print(f"run: {r['robots']} robots, {r['schedule_s']:.0f} s of schedule time, {n} robot cycles, "
          f"{r['messages']} messages, {r['dropped']} dropped, wall {r['wall_s']:.1f} s")
    print(f"observer call per cycle: wall median {1e6 * _pct(HOOK.wall, 50):.0f} us, p99 "
          f"{1e6 * _pct(HOOK.wall, 99):.0f} us (CPU median {1e6 * _pct(HOOK.cpu, 50):.0f} us, p99 "
          f"{1e6 * _pct(HOOK.cpu, 99):.0f} us)")
    print(f"link capture calls: {len(LINK.wall)}, wall median {1e6 * _pct(LINK.wall, 50):.1f} us, p99 "
          f"{1e6 * _pct(LINK.wall, 99):.1f} us")
    print(f"recording in the control thread per robot cycle (observer + link): wall mean {1e6 * hook_per_cycle:.0f} us"
          f" (CPU {1e6 * hook_cpu_per_cycle:.0f} us) = {100 * hook_per_cycle / 0.1:.2f} % of the 0.1 s period")
    print(f"whole control cycle (observer included): wall median {1e6 * cyc_med:.0f} us, p99 "
          f"{1e6 * _pct(CYCLE.wall, 99):.0f} us (CPU median {1e6 * _pct(CYCLE.cpu, 50):.0f} us); the recording's "
          f"share of it (its mean per cycle / the cycle's median): {100 * hook_per_cycle / cyc_med:.1f} % wall, "
          f"{100 * hook_cpu_per_cycle / _pct(CYCLE.cpu, 50):.1f} % CPU")
    print(f"writer thread (off the control path) per robot cycle: CPU {1e6 * sum(WRITER.cpu) / n:.0f} us")
    per_robot_s = r["bytes"] / r["robots"] / r["schedule_s"]
    ros = " (with ROS 2 channels)" if args.ros2 else ""
    print(f"file: {r['bytes'] / 1e6:.2f} MB = {per_robot_s / 1e3:.2f} kB per robot and second{ros}")
    if r["robots"] == 3 and r["schedule_s"] >= 600:
        print(f"a {r['schedule_s'] / 60:.0f}-minute three-robot run, measured: {r['bytes'] / 1e6:.1f} MB{ros}")
    else:
        print(f"a 10-minute three-robot run, extrapolated: {3 * 600 * per_robot_s / 1e6:.1f} MB{ros} "
              "(--scenario line measures one)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
