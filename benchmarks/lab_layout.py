"""The lab layout on one machine, for the benchmarks: the TCP emulator (``aria-emulator --tcp``, SIP cycles
spread as real robots' are), the group server and one agent process per robot (``rhlf run --role ...``) over
Zenoh on loopback, as on one onboard PC per robot and a workstation, except that here they share the cores.

:func:`run_lab_layout` runs it and returns, per robot, the SIP -> command latencies of its running cycles
(wall time, from the serial read that returned the SIP's last byte to the command written), per process the
CPU time it used per second of wall time in the steady window (every robot running; the share of one core),
and per process what its team-bus endpoint received (messages, bytes, per second: an agent's from the team's
start to the end of its run, the server's over its endpoint's life).
"""
from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rhlf.runtime.runlog import read_run_csv

_BUS_LINE = re.compile(r"team bus at the (start|end): received (\d+) messages \((\d+) bytes, (\d+) rejected\) "
                       r"in ([\d.]+) s")
_TICK = os.sysconf("SC_CLK_TCK")


@dataclass
class Robot:
    """One robot of the layout: profile, name, start pose (m, m, rad)."""

    profile: str
    name: str
    pose: tuple[float, float, float]


@dataclass
class LabRun:
    """What one run measured (see the module docstring); times in s."""

    latency_s: dict[str, np.ndarray]
    cpu_share: dict[str, float]
    """Role (``server``, ``emulator`` or a robot name) -> CPU s per wall s in the steady window."""
    bus: dict[str, tuple[float, float]]
    """Role -> (messages / s, bytes / s) its team-bus endpoint received."""
    decision_s: dict[str, np.ndarray] = field(default_factory=dict)
    window_s: float = 0.0
    load: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """The machine's load averages (1, 5, 15 min) at the end of the window."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cpu_s(pid: int) -> float:
    """User + system CPU time (s) of process ``pid`` and its threads so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / _TICK


def _wait_listening(port: int, proc: subprocess.Popen, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while proc.poll() is None and time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
            return
        except OSError:
            time.sleep(0.2)
    raise RuntimeError(f"the server's router did not listen on port {port} within {timeout_s:g} s")


def _all_running(folder: Path, names: list[str]) -> bool:
    for n in names:
        p = folder / f"benchlab_{n}.csv"
        if not p.exists() or ",running," not in p.read_text(errors="replace"):
            return False
    return True


def _write_config(folder: Path, scenario: str, gains: str, port: int, urls: dict[str, str],
                  robots: list[Robot], server_timeout_s: float) -> Path:
    cfg = folder / "lab.toml"
    tables = "".join(f'[robots.{r.name}]\nport = "{urls[r.name]}"\nprofile = "{r.profile}"\n' for r in robots)
    cfg.write_text(f'[team]\nname = "benchlab"\nclock = "real"\nlog_dir = "{folder}"\n'
                   f'server_timeout_s = {server_timeout_s}\n'
                   f'[scenario]\nfile = "{scenario}"\ngains = "{gains}"\n[camera]\nsource = "none"\n'
                   f'[bus]\nbackend = "zenoh"\nlisten = ["tcp/127.0.0.1:{port}"]\nconnect = ["tcp/127.0.0.1:{port}"]\n'
                   + tables)
    return cfg


def run_lab_layout(scenario: str, robots: list[Robot], gains: str, seconds: float, folder: Path,
                   server_timeout_s: float = 2.0, walls: list[tuple[float, float, float, float]] = ()) -> LabRun:
    """Run ``scenario`` (a built-in name or a TOML path) for ``seconds`` of schedule time in the lab layout;
    ``server_timeout_s``: the agents' (``team.server_timeout_s``; longer than the default 0.5 s, as a stall of
    the server's loop on a shared machine would hold the team until an operator's resume)."""
    folder.mkdir(parents=True, exist_ok=True)
    emu_args = [a for r in robots for a in ("--robot", f"{r.profile}:{r.name}@{r.pose[0]},{r.pose[1]},{r.pose[2]}")]
    emu_args += ["--wall=" + ",".join(str(c) for c in w) for w in walls]       # "=": a wall may start with "-"
    emu = subprocess.Popen([sys.executable, "-m", "aria_tools.emulate", "--tcp", "0", "--sip-phases", "spread",
                            *emu_args], stdout=subprocess.PIPE, text=True)
    procs: dict[str, subprocess.Popen] = {}
    try:
        urls = {}
        while len(urls) < len(robots):
            line = emu.stdout.readline()
            if not line:
                raise RuntimeError("aria-emulator ended before printing its endpoints")
            name, url = line.split()[:2]
            urls[name] = url
        port = _free_port()
        cfg = _write_config(folder, scenario, gains, port, urls, robots, server_timeout_s)
        base = [sys.executable, "-m", "aria_tools.rhlf_cli", "run", str(cfg), "--duration", str(seconds), "-v"]
        roles = {"server": ["--role", "server"], **{r.name: ["--role", "agent", "--robot", r.name] for r in robots}}
        for role, args in roles.items():
            with open(folder / f"{role}.err", "w") as err:
                procs[role] = subprocess.Popen(base + args, stdin=subprocess.DEVNULL, stderr=err)
            if role == "server":
                _wait_listening(port, procs[role])      # the agents connect to its router: it must be up first
        names = [r.name for r in robots]
        deadline = time.monotonic() + 180.0
        while not _all_running(folder, names):
            ended = [role for role, p in procs.items() if p.poll() is not None]
            if ended or time.monotonic() > deadline:
                words = {role: (folder / f"{role}.err").read_text(errors="replace").splitlines()[-3:]
                         for role in ended or ["server"]}
                raise RuntimeError(f"the team did not start ({'ended: ' + ', '.join(ended) if ended else 'timeout'}):"
                                   f" {words}")
            time.sleep(0.5)
        pids = {**{role: p.pid for role, p in procs.items()}, "emulator": emu.pid}
        t_a, cpu_a = time.monotonic(), {role: _cpu_s(pid) for role, pid in pids.items()}
        while time.monotonic() - t_a < 0.7 * seconds and all(p.poll() is None for p in procs.values()):
            time.sleep(0.2)
        t_b, cpu_b = time.monotonic(), {role: _cpu_s(pid) for role, pid in pids.items()}
        load = os.getloadavg()
        for role, p in procs.items():
            try:
                p.wait(timeout=seconds + 120)
            except subprocess.TimeoutExpired:
                tail = "".join((folder / f"{role}.err").read_text().splitlines(keepends=True)[-5:])
                raise RuntimeError(f"the {role} process did not end; its last words:\n{tail}") from None
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.terminate()
        emu.terminate()
        emu.wait(10)
    window = t_b - t_a
    latency, decision = {}, {}
    for n in names:
        tr = read_run_csv(folder / f"benchlab_{n}.csv")[n]
        run = tr["state"] == "running"
        latency[n] = tr["latency_s"][run][np.isfinite(tr["latency_s"][run])]
        decision[n] = tr["decision_time_s"][run][np.isfinite(tr["decision_time_s"][run])]
    bus = {}
    for role in procs:      # from the team's start (an agent) or the endpoint's opening (the server) to the end
        found = {m[1]: (int(m[2]), int(m[3]), float(m[5]))
                 for m in _BUS_LINE.finditer((folder / f"{role}.err").read_text(errors="replace"))}
        if "end" in found:
            (m0, b0, t0), (m1, b1, t1) = found.get("start", (0, 0, 0.0)), found["end"]
            bus[role] = ((m1 - m0) / (t1 - t0), (b1 - b0) / (t1 - t0))
    return LabRun(latency, {role: (cpu_b[role] - cpu_a[role]) / window for role in pids}, bus, decision, window,
                  load)
