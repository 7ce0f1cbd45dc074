"""Fault benchmark of the lab layout: what stops each robot, and how fast, when a part of the team fails.

The lab layout in real time, as in ``examples/lab-tcp-emulator.toml``: three robots on the TCP emulator
(here, in this process, so that every command a robot receives is logged with its time and its true speed
is sampled every 5 ms), the group server and one agent per robot, each ``rhlf run`` in its own process,
Zenoh on loopback. The agents reach the server through a TCP relay in this process, which can hold every byte
(a bus outage: the bytes wait, as on a WiFi link that drops out, and go on when it returns) or delay each
chunk the server's router sends to an agent by a random 0..J s, in order (bus jitter: every message an agent
receives crosses one jittered leg).

For each fault, one at a time, on a fresh team driving the ``switch`` scenario: SIGKILL and SIGSTOP of the
server, SIGKILL, SIGSTOP and SIGHUP of each agent, a bus outage, an unplugged serial link. Per fault and per
affected robot: the time from the fault until the robot receives a stop command (zero velocity, ENABLE 0 or
CLOSE; or the firmware watchdog's stop when nothing can reach it) and until its true speed is zero. Then the
fault is undone where it can be (SIGCONT, the bus back, the process restarted) and the robots are watched for
motion before the operator's ``resume`` (there must be none), then after it. Finally, with 300 ms of jitter on
the bus from the launch (the start's clock-offset preflight under one-way jitter included), the team runs for
five minutes and every hold while the leader drives its program is counted (a false hold: nothing failed).

Goals: server or bus lost: every robot, the leader included, receives a stop within 0.6 s and stands still
within that plus its braking time at its deceleration; an agent ended by a catchable signal: its robot
receives a stop within 0.3 s; SIGKILL or SIGSTOP of an agent, an unplugged link: stopped by the firmware
watchdog within its time plus braking; no command ever beyond a robot's limits; after each fault the team
moves again only on an explicit resume; with 300 ms of jitter, no false hold in 5 minutes.

Run: ``python benchmarks/fault_lab.py`` (about 10 minutes; ``--jitter-s 60`` for a shorter jitter run,
``--only server-kill,agent-hup-R2`` for some faults, ``--only jitter`` for the jitter run alone). Results: a table on stdout and ``fault_lab.json``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path

from aria_link.emulator import Emulator, RobotSpec

POSES = {"R1": (0.5, 1.5, 0.0), "R2": (0.0, 2.5, -math.pi / 2), "R3": (0.5, 0.0, math.pi / 2)}
PROFILES = {"R1": "amigo-sh", "R2": "p3dx-sh", "R3": "p3dx-sh"}
GOAL_TEAM_STOP_S = 0.6
GOAL_SIGNAL_STOP_S = 0.3


# ------------------------------------------------------------------------------------------ the bus relay

class Relay:
    """A TCP relay on loopback from the agents to the server's bus port that can hold every byte (``held``)
    or delay each chunk the server's router sends to an agent by 0..``jitter_s`` s, in order (so every message
    an agent receives, postures of the others and the server's own, crosses one jittered leg)."""

    def __init__(self, upstream_port: int, seed: int = 1) -> None:
        self.upstream = upstream_port
        self.held = threading.Event()          # set: a bus outage (bytes wait)
        self.jitter_s = 0.0
        self._rng = random.Random(seed)
        self._lock = threading.Lock()
        self._server = socket.create_server(("127.0.0.1", 0))
        self.port = self._server.getsockname()[1]
        self._conns: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self._server.accept()
            except OSError:
                return
            try:
                up = socket.create_connection(("127.0.0.1", self.upstream))
            except OSError:
                client.close()
                continue
            for s in (client, up):
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._conns += [client, up]
            for a, b, jittered in ((client, up, False), (up, client, True)):
                q: deque = deque()
                cond = threading.Condition()
                threading.Thread(target=self._read, args=(a, q, cond, jittered), daemon=True).start()
                threading.Thread(target=self._write, args=(b, q, cond), daemon=True).start()

    def _delay(self) -> float:
        with self._lock:
            return self._rng.uniform(0.0, self.jitter_s) if self.jitter_s > 0 else 0.0

    def _read(self, src: socket.socket, q: deque, cond: threading.Condition, jittered: bool) -> None:
        """Queue what ``src`` sends; ``jittered``: each chunk delayed by 0..jitter_s (in order)."""
        last = 0.0
        while True:
            try:
                data = src.recv(65536)
            except OSError:
                data = b""
            with cond:
                if not data:
                    q.append((0.0, b""))
                    cond.notify()
                    return
                last = max(last, time.monotonic() + (self._delay() if jittered else 0.0))
                q.append((last, data))
                cond.notify()

    def _write(self, dst: socket.socket, q: deque, cond: threading.Condition) -> None:
        while True:
            with cond:
                while not q:
                    cond.wait()
                due, data = q[0]
            if not data:
                dst.close()
                return
            wait = due - time.monotonic()
            if wait > 0 or self.held.is_set():
                time.sleep(max(wait, 0.002))
                continue
            with cond:
                q.popleft()
            try:
                dst.sendall(data)
            except OSError:
                return

    def close(self) -> None:
        self._server.close()
        for s in self._conns:
            try:
                s.close()
            except OSError:
                pass


# ------------------------------------------------------------------------------------------ one team

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Sample:
    t: float
    v: dict[str, tuple[float, float]]
    trips: dict[str, int]


class Team:
    """Emulator, relay, server and agents of one trial; samples the robots' true speeds every 5 ms."""

    def __init__(self, folder: Path, duration_s: float = 400.0, seed: int = 1, jitter_s: float = 0.0) -> None:
        self.folder = folder
        folder.mkdir(parents=True, exist_ok=True)
        self.emu = Emulator([RobotSpec(PROFILES[n], name=n, pose=p) for n, p in POSES.items()], "tcp", tcp_port=0)
        bus_port = _free_port()
        self.relay = Relay(bus_port, seed)
        self.relay.jitter_s = jitter_s
        robots = "".join(f'[robots.{n}]\nport = "{self.emu.urls[n]}"\nprofile = "{PROFILES[n]}"\n' for n in POSES)
        self.cfg = folder / "lab.toml"
        self.cfg.write_text(f'[team]\nname = "faultlab"\nclock = "real"\nlog_dir = "{folder}"\n'
                            f'[scenario]\nfile = "switch"\ngains = "paper"\n[camera]\nsource = "none"\n'
                            f'[bus]\nbackend = "zenoh"\nlisten = ["tcp/127.0.0.1:{bus_port}"]\n'
                            f'connect = ["tcp/127.0.0.1:{self.relay.port}"]\n{robots}')
        self.duration_s = duration_s
        self.procs: dict[str, subprocess.Popen] = {}
        self._samples: list[Sample] = []
        self._samples_lock = threading.Lock()
        self._stop = threading.Event()
        self._sampler = threading.Thread(target=self._sample, daemon=True)
        self._sampler.start()
        self.bus_port = bus_port
        self.start("server")
        for n in POSES:
            self.start(n)

    def _server_listening(self, timeout: float = 60.0) -> bool:
        """Wait until the server's bus endpoint accepts connections (an agent that finds no server gives up)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            try:
                socket.create_connection(("127.0.0.1", self.bus_port), 0.5).close()
                return True
            except OSError:
                time.sleep(0.05)
        return False

    def start(self, who: str) -> None:
        if who != "server" and not self._server_listening():
            raise RuntimeError("the group server did not listen within 60 s")
        role = ["--role", "server"] if who == "server" else ["--role", "agent", "--robot", who]
        err = open(self.folder / f"{who}.err", "a")
        self.procs[who] = subprocess.Popen(
            [sys.executable, "-m", "aria_tools.rhlf_cli", "run", str(self.cfg), "--duration", str(self.duration_s),
             *role], stdin=subprocess.PIPE if who == "server" else subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=err, text=True, preexec_fn=_default_signals)
        err.close()

    def operator(self, line: str) -> None:
        p = self.procs["server"]
        p.stdin.write(line + "\n")
        p.stdin.flush()

    def _sample(self) -> None:
        while not self._stop.is_set():
            s = Sample(time.monotonic(), self.emu.true_velocities(),
                       {r.name: r.firmware.stats.watchdog_trips for r in self.emu.robots})
            with self._samples_lock:
                self._samples.append(s)
            self._stop.wait(0.005)

    @property
    def samples(self) -> list[Sample]:
        """The samples so far (a copy)."""
        with self._samples_lock:
            return list(self._samples)

    def moving(self, name: str, threshold: float = 0.02) -> bool:
        v, w = self.emu[name].true_velocity
        return abs(v) > threshold or abs(w) > 0.05

    def wait(self, cond, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            time.sleep(0.01)
        return cond()

    def close(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    p.send_signal(signal.SIGCONT)
                    p.terminate()
                except ProcessLookupError:
                    pass
        for p in self.procs.values():
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
        self._stop.set()
        self._sampler.join(5)
        self.relay.close()
        self.emu.close()


def _default_signals() -> None:
    for sig in (signal.SIGINT, signal.SIGHUP, signal.SIGTERM, signal.SIGQUIT):
        signal.signal(sig, signal.SIG_DFL)


# ------------------------------------------------------------------------------------------ measuring

def _is_stop(cmd) -> bool:
    return (cmd.name == "VEL" and cmd.arg == 0) or (cmd.name == "ENABLE" and cmd.arg == 0) or \
        cmd.name in ("CLOSE", "STOP", "E_STOP", "ESTOP")


def stop_times(team: Team, name: str, t_fault: float) -> tuple[float | None, str, float | None]:
    """(s until the robot received a stop, what stopped it, s until its true speed was zero)."""
    t_cmd = next((c.t_s for c in list(team.emu[name].commands) if c.t_s >= t_fault and _is_stop(c)), None)
    samples = team.samples
    trips0 = next((s.trips[name] for s in samples if s.t >= t_fault), None)
    t_trip = next((s.t for s in samples if s.t >= t_fault and s.trips[name] != trips0), None)
    how, t_stop = "command", t_cmd
    if t_trip is not None and (t_cmd is None or t_trip < t_cmd):
        how, t_stop = "watchdog", t_trip
    t_still = next((s.t for s in samples if s.t >= t_fault and s.v[name] == (0.0, 0.0)), None)
    return (None if t_stop is None else t_stop - t_fault, how if t_stop is not None else "none",
            None if t_still is None else t_still - t_fault)


def _text(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


def speeds_at(team: Team, t: float) -> dict[str, float]:
    samples = team.samples
    s = next((s for s in samples if s.t >= t), samples[-1])
    return {n: abs(v[0]) for n, v in s.v.items()}


def beyond_limits(team: Team) -> int:
    """Commands beyond the robots' limits (0.75 m/s, 100 deg/s for every robot of this layout)."""
    n = 0
    for r in team.emu.robots:
        for c in list(r.commands):
            if (c.name == "VEL" and abs(c.arg or 0) > 750) or (c.name == "RVEL" and abs(c.arg or 0) > 100):
                n += 1
    return n


@dataclass
class Row:
    fault: str
    robot: str
    stop_s: float | None
    how: str
    still_s: float | None
    goal: str
    met: bool


@dataclass
class Trial:
    fault: str
    rows: list[Row] = field(default_factory=list)
    stopped: list[str] = field(default_factory=list)
    """Robots standing still when the fault was undone."""
    moved_before_resume: list[str] = field(default_factory=list)
    """Of those, the ones that moved before the operator's resume (none may)."""
    moved_after_resume: list[str] = field(default_factory=list)
    beyond_limits: int = 0
    note: str = ""


def _braking(v: float, decel: float = 0.3) -> float:
    return v / decel


FAULTS = ["server-kill", "server-stop", "bus-outage"] + \
    [f"agent-{k}-{r}" for k in ("hup", "kill", "stop") for r in POSES] + ["unplug-R2"]


def run_fault(fault: str, folder: Path) -> Trial:
    team = Team(folder / fault)
    trial = Trial(fault)
    try:
        if not team.wait(lambda: all(team.moving(n) for n in POSES), 90):
            trial.note = "the team did not start driving within 90 s"
            return trial
        time.sleep(3.0)                                       # steady formation
        parts = fault.split("-")
        action = parts[1] if parts[0] in ("server", "agent") else parts[0]
        target = parts[-1]
        affected = list(POSES) if parts[0] in ("server", "bus") else [target]
        t_f = time.monotonic()
        v_at = speeds_at(team, t_f)
        if fault == "server-kill":
            team.procs["server"].send_signal(signal.SIGKILL)
        elif fault == "server-stop":
            team.procs["server"].send_signal(signal.SIGSTOP)
        elif fault == "bus-outage":
            team.relay.held.set()
        elif fault.startswith("agent-"):
            sig = {"hup": signal.SIGHUP, "kill": signal.SIGKILL, "stop": signal.SIGSTOP}[action]
            team.procs[target].send_signal(sig)
        elif fault.startswith("unplug-"):
            team.emu.unplug(target)
        team.wait(lambda: not any(team.moving(n, 0.0) for n in affected), 8.0)
        time.sleep(1.0)
        for n in affected:
            stop_s, how, still_s = stop_times(team, n, t_f)
            wd = team.emu[n].firmware.watchdog_s
            brake = _braking(v_at[n])
            if fault.startswith(("server", "bus")):
                goal, limit = f"stop <= {GOAL_TEAM_STOP_S} s, still <= +{brake:.2f} s", GOAL_TEAM_STOP_S
            elif action == "hup":
                goal, limit = f"stop <= {GOAL_SIGNAL_STOP_S} s", GOAL_SIGNAL_STOP_S
            else:
                goal, limit = f"watchdog <= {wd:g} s, still <= +{brake:.2f} s", wd + 0.2
            met = stop_s is not None and stop_s <= limit and (still_s is not None and still_s <= limit + brake + 0.2
                                                              or action == "hup")
            trial.rows.append(Row(fault, n, stop_s, how, still_s, goal, met))
        # undo the fault, then: nothing may move before the operator's resume
        if fault == "server-stop":
            team.procs["server"].send_signal(signal.SIGCONT)
        elif fault == "bus-outage":
            team.relay.held.clear()
        elif fault.startswith("agent-") and action == "stop":
            team.procs[target].send_signal(signal.SIGCONT)
        elif fault == "server-kill":
            team.procs["server"].wait(10)
            seen = _text(team.folder / "server.err").count("holding")
            team.start("server")        # the resume must find it running: wait until it reports the hold
            team.wait(lambda: _text(team.folder / "server.err").count("holding") > seen, 90)
        elif fault.startswith("agent-"):
            team.procs[target].wait(10)
            team.start(target)          # the resume must find it running: wait until it says it holds
            team.wait(lambda: "joined a team already running" in _text(team.folder / f"faultlab_{target}.csv"), 90)
        elif fault.startswith("unplug-"):
            team.emu.replug(target)
        t_undo = time.monotonic()
        stopped = [n for n, v in speeds_at(team, t_undo).items() if v == 0.0]
        team.wait(lambda: False, 6.0)                   # watch: 6 s without a resume
        trial.stopped = stopped
        trial.moved_before_resume = sorted({n for s in team.samples if s.t >= t_undo
                                            for n, (v, w) in s.v.items() if n in stopped and abs(v) > 0.02})
        team.operator("resume")
        team.wait(lambda: all(team.moving(n) for n in POSES), 10.0)
        trial.moved_after_resume = [n for n in POSES if team.moving(n)]
        trial.beyond_limits = beyond_limits(team)
    finally:
        team.close()
    return trial


def run_jitter(folder: Path, seconds: float, jitter_s: float) -> dict:
    """The team under ``jitter_s`` of bus jitter for ``seconds``: holds counted from the agents' logs."""
    from rhlf.formation.scenario import load_scenario
    from rhlf.runtime.runlog import read_run_csv

    driving_until = load_scenario("switch").leader.end     # holds after the leader's program ends are its stop

    t_launch = time.monotonic()
    team = Team(folder / "jitter", duration_s=seconds + 10, jitter_s=jitter_s)   # from the start: the preflight too
    try:
        started = team.wait(lambda: all(team.moving(n) for n in POSES), 120)
        start_s = time.monotonic() - t_launch
        t0 = time.monotonic()
        team.wait(lambda: all(p.poll() is not None for p in team.procs.values()), seconds + 60)
        wall = time.monotonic() - t0
    finally:
        team.close()
    holds = {}
    for n in POSES:
        path = folder / "jitter" / f"faultlab_{n}.csv"
        if not path.exists():
            continue
        tracks = read_run_csv(path)
        if n not in tracks:
            continue
        track = tracks[n]
        rows = [(t, st, why) for t, st, why in zip(track.t, track["state"], track["reason"]) if t < driving_until]
        reasons = [why for (_, a, _), (_, b, why) in zip(rows, rows[1:]) if b == "holding" != a]
        holds[n] = len(reasons)
        if reasons:
            print(f"  {n}: first hold: {reasons[0]}")
    return {"started": started, "start_s": start_s, "seconds": wall, "jitter_s": jitter_s, "holds": holds,
            "false_holds": sum(holds.values())}


def _fmt(x: float | None) -> str:
    return "never" if x is None else f"{x:.3f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="", help="comma-separated faults (default all; 'jitter': only the jitter run): "
                    + ", ".join(FAULTS))
    ap.add_argument("--jitter-s", type=float, default=300.0, help="length of the jitter run (s; 0: none)")
    ap.add_argument("--jitter", type=float, default=0.3, help="bus jitter of that run (s)")
    ap.add_argument("--out", default=None, help="folder for the logs and fault_lab.json (default: a temporary one)")
    args = ap.parse_args(argv)
    folder = Path(args.out or tempfile.mkdtemp(prefix="fault_lab-"))
    faults = [] if args.only == "jitter" else [f for f in args.only.split(",") if f] or FAULTS
    trials = []
    print(f"{'fault':<15} {'robot':<5} {'stop (s)':>9} {'by':<9} {'still (s)':>9}  goal                               met")
    for f in faults:
        t = run_fault(f, folder)
        trials.append(t)
        for r in t.rows:
            print(f"{r.fault:<15} {r.robot:<5} {_fmt(r.stop_s):>9} {r.how:<9} {_fmt(r.still_s):>9}  {r.goal:<34} "
                  f"{'yes' if r.met else 'NO'}")
        print(f"{'':<15} stopped: {', '.join(t.stopped) or 'none'}; of them moved before the resume: "
              f"{', '.join(t.moved_before_resume) or 'none'}; moving after it: "
              f"{', '.join(t.moved_after_resume) or 'none'}; commands beyond limits: {t.beyond_limits}"
              + (f"; {t.note}" if t.note else ""), flush=True)
    jitter = run_jitter(folder, args.jitter_s, args.jitter) if args.jitter_s > 0 else None
    if jitter is not None:
        print(f"jitter {jitter['jitter_s']:.1f} s from the start: "
              + (f"driving {jitter['start_s']:.0f} s after the launch" if jitter["started"] else "never started")
              + f"; for {jitter['seconds']:.0f} s: holds {jitter['holds']} "
              f"(goal 0 false holds: {'met' if jitter['false_holds'] == 0 else 'NOT met'})")
    (folder / "fault_lab.json").write_text(json.dumps({"trials": [asdict(t) for t in trials], "jitter": jitter},
                                                      indent=1))
    print(f"logs and fault_lab.json in {folder}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
