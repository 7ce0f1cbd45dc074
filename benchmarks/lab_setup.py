"""The lab layout's files and processes, for the tests and benchmarks that run it on one machine: the robots on a
TCP emulator in the calling process (so their true poses and speeds can be watched), the group server, each agent
and any viewer a separate ``rhlf`` process, the Zenoh bus on loopback. :func:`column_scenario` and
:func:`lab_config` write the scenario and the lab configuration; :class:`LabProcesses` starts and ends the
processes. (:mod:`lab_layout` runs the emulator as its own process too, for the CPU figures.)

Used by ``tests/test_recording_lab.py``, ``tests/test_runtime_lab_faults.py`` and ``benchmarks/bench_recording.py``
(tests put this folder on ``sys.path``).
"""
from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable, Mapping, Sequence

from aria_link.clock import RealClock
from aria_link.emulator import Emulator, RobotSpec


def column_scenario(robots: Sequence[tuple[str, float]], duration_s: float, v: float, w: float = 0.0,
                    name: str = "line") -> str:
    """A scenario's TOML: ``robots`` (name, x m) on the x axis heading +x, the first the group leader driving at
    v (m/s), w (rad/s) for ``duration_s`` (s), each other following the one before 1 m behind it (SBOS)."""
    places = "".join(f"{n} = {{ x = {x:g}, y = 0.0, theta_deg = 0.0 }}\n" for n, x in robots)
    column = "".join(f'{n} = {{ kind = "sbos", leader = "{lead}", l = 1.0, psi_deg = 180.0 }}\n'
                     for (lead, _), (n, _) in zip(robots, robots[1:]))
    return (f'name = "{name}"\ndt = 0.1\nduration = {duration_s:g}\nbearing = "leader"\n'
            f'group_leader = "{robots[0][0]}"\n[robots]\n{places}'
            f"[[leader]]\nt0 = 0.0\nt1 = {duration_s:g}\nv = {v:g}\nw = {w:g}\n"
            f'[formations.column]\n{column}[[schedule]]\nt = 0.0\nformation = "column"\n'
            f'[[phases]]\nname = "all"\nt0 = 0.0\nt1 = {duration_s:g}\n')


def lab_config(team: str, zport: int, urls: Mapping[str, str], gains: str = "constant",
               log_dir: Path | None = None, scenario_file: str = "line.toml") -> str:
    """A lab configuration's TOML: real time, no camera (robots placed by the scenario), the Zenoh bus listening
    and connecting on loopback port ``zport``, one ``[robots.NAME]`` per emulated robot's URL."""
    robots = "".join(f'[robots.{n}]\nport = "{u}"\n' for n, u in urls.items())
    logs = f'log_dir = "{log_dir}"\n' if log_dir is not None else ""
    return (f"# lab layout\n[team]\nname = \"{team}\"\nclock = \"real\"\n{logs}"
            f'[scenario]\nfile = "{scenario_file}"\ngains = "{gains}"\n[camera]\nsource = "none"\n'
            f'[bus]\nbackend = "zenoh"\nlisten = ["tcp/127.0.0.1:{zport}"]\nconnect = ["tcp/127.0.0.1:{zport}"]\n'
            + robots)


def free_port() -> int:
    """A TCP port free on loopback now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LabProcesses:
    """The emulated robots (``specs``, on TCP, real time) in this process, the scenario and the lab configuration
    in ``folder``, and the ``rhlf`` processes started with :meth:`start`; :meth:`close` ends every one (SIGTERM,
    then SIGKILL after 20 s) and the emulator."""

    def __init__(self, folder: Path, specs: Sequence[RobotSpec], scenario: str, team: str, gains: str = "constant",
                 log_dir: Path | None = None) -> None:
        self.folder = folder
        self.emu = Emulator(list(specs), "tcp", clock=RealClock(), tcp_port=0)
        self.zport = free_port()
        (folder / "line.toml").write_text(scenario)
        self.cfg = folder / "lab.toml"
        self.cfg.write_text(lab_config(team, self.zport, self.emu.urls, gains, log_dir))
        self.procs: list[subprocess.Popen] = []

    def start(self, *args: str, log_name: str | None = None) -> subprocess.Popen:
        """Start ``rhlf ARGS...``, its output into a log file (``p.log_path``)."""
        log = open(self.folder / (log_name or f"p{len(self.procs)}.log"), "w")
        p = subprocess.Popen([sys.executable, "-m", "aria_tools.rhlf_cli", *args], stdin=subprocess.PIPE,
                             stdout=log, stderr=subprocess.STDOUT, text=True)
        p.log_path = log.name
        self.procs.append(p)
        return p

    def text(self, p: subprocess.Popen) -> str:
        """What process ``p`` has written so far."""
        return Path(p.log_path).read_text(errors="replace")

    def listening(self) -> bool:
        """True once the server's Zenoh router listens (the agents connect to it)."""
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", self.zport)) == 0

    def wait(self, cond: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Wait (wall time, polling) until ``cond()``; raise AssertionError with every process's last words."""
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > deadline:
                logs = "\n".join(f"--- {p.args[3:]}\n" + self.text(p)[-3000:] for p in self.procs)
                raise AssertionError(f"{what} not within {timeout_s} s\n{logs}")
            time.sleep(0.02)

    def speeds(self) -> dict[str, float]:
        """Each robot's true speed now (m/s, absolute)."""
        return {n: abs(v) for n, (v, _) in self.emu.true_velocities().items()}

    def close(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        self.emu.close()
