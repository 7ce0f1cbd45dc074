"""The lab layout in real time: the robots on a TCP emulator (in this process, so their true speeds can be
watched), the group server and each agent a separate ``rhlf run`` process, the Zenoh bus on loopback.

Conditions are waited on with generous timeouts; nothing here asserts a speed goal (``benchmarks/`` measure
the stop times).
"""
from __future__ import annotations

import io
import os
import signal
import socket
import subprocess
import sys
import time
from csv import DictReader
from pathlib import Path

import pytest

pytest.importorskip("zenoh", reason="the lab layout needs the Zenoh bus (the 'team' extra)")

from aria_link.clock import RealClock  # noqa: E402
from aria_link.emulator import Emulator, RobotSpec  # noqa: E402

pytestmark = [pytest.mark.realtime, pytest.mark.skipif(os.name != "posix", reason="needs POSIX signals")]

SCENARIO = """
name = "long-line"
dt = 0.1
duration = 120.0
bearing = "leader"
group_leader = "R1"
[robots]
R1 = { x = 1.0, y = 0.0, theta_deg = 0.0 }
R2 = { x = 0.0, y = 0.0, theta_deg = 0.0 }
[[leader]]
t0 = 0.0
t1 = 120.0
v = 0.15
w = 0.0
[formations.column]
R2 = { kind = "sbos", leader = "R1", l = 1.0, psi_deg = 180.0 }
[[schedule]]
t = 0.0
formation = "column"
[[phases]]
name = "all"
t0 = 0.0
t1 = 120.0
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _config(tmp_path: Path, urls: dict[str, str], zport: int, extra: str = "") -> str:
    (tmp_path / "line.toml").write_text(SCENARIO)
    return f"""# lab layout test{extra}
[team]
name = "faults"
clock = "real"
[scenario]
file = "line.toml"
gains = "constant"
[camera]
source = "none"
[bus]
backend = "zenoh"
listen = ["tcp/127.0.0.1:{zport}"]
connect = ["tcp/127.0.0.1:{zport}"]
[robots.R1]
port = "{urls['R1']}"
[robots.R2]
port = "{urls['R2']}"
"""


class Lab:
    """The emulator here, ``rhlf run`` processes for the roles; every process is ended on exit."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp = tmp_path
        self.emu = Emulator([RobotSpec("amigo-sh", name="R1", pose=(1.0, 0.0, 0.0)),
                             RobotSpec("p3dx-sh", name="R2", pose=(0.0, 0.0, 0.0))], "tcp", clock=RealClock(),
                            tcp_port=0)
        self.zport = _free_port()
        self.cfg = tmp_path / "lab.toml"
        self.cfg.write_text(_config(tmp_path, self.emu.urls, self.zport))
        self.procs: list[subprocess.Popen] = []

    def start(self, role: str, robot: str | None = None, cfg: Path | None = None) -> subprocess.Popen:
        args = [sys.executable, "-m", "aria_tools.rhlf_cli", "run", str(cfg or self.cfg), "--role", role,
                "--out", str(self.tmp / f"out-{role}-{robot or ''}-{len(self.procs)}")]
        if robot:
            args += ["--robot", robot, "-v"]
        log = open(self.tmp / f"{role}-{robot or ''}-{len(self.procs)}.log", "w")
        p = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=log, stderr=subprocess.STDOUT, text=True)
        p.log_path = log.name
        self.procs.append(p)
        if role == "server":         # agents connect to its Zenoh router: start them once it listens
            self.wait(lambda: p.poll() is not None or self._listening(), 60.0, "the server's bus listening")
        return p

    def _listening(self) -> bool:
        with socket.socket() as s:
            return s.connect_ex(("127.0.0.1", self.zport)) == 0

    def speeds(self) -> dict[str, float]:
        return {n: abs(v) for n, (v, _) in self.emu.true_velocities().items()}

    def wait(self, cond, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > deadline:
                logs = "\n".join(f"--- {p.args[5:]}\n" + Path(p.log_path).read_text()[-3000:] for p in self.procs)
                raise AssertionError(f"{what} not within {timeout_s} s\n{logs}")
            time.sleep(0.02)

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


@pytest.fixture
def lab(tmp_path):
    lab = Lab(tmp_path)
    try:
        yield lab
    finally:
        lab.close()


def test_sigkill_of_the_server_process_stops_the_team_the_leader_included(lab):
    lab.start("server")
    agents = [lab.start("agent", "R1"), lab.start("agent", "R2")]
    lab.wait(lambda: lab.speeds()["R1"] > 0.1, 90.0, "the leader driving its program")
    lab.procs[0].send_signal(signal.SIGKILL)
    lab.wait(lambda: all(v == 0.0 for v in lab.speeds().values()), 10.0, "every robot standing still")
    lab.wait(lambda: all(_csv_has(lab, r, "no heartbeat from the group server") for r in ("R1", "R2")), 10.0,
             "each agent's log saying why it holds")
    assert all(a.poll() is None for a in agents), "the agents hold; they do not exit"
    # a restarted server finds the team holding and moves it only on the operator's resume
    server = lab.start("server")
    lab.wait(lambda: "the team is holding at schedule time" in _text(server), 60.0, "the new server finding the hold")
    assert all(v == 0.0 for v in lab.speeds().values()), "nothing moved before the resume"
    assert all("following group server epoch" in _text(a) for a in agents), "the new epoch accepted while holding"
    server.stdin.write("resume\n")
    server.stdin.flush()
    lab.wait(lambda: lab.speeds()["R1"] > 0.05, 30.0, "the team moving after the resume")


def test_an_agent_restarted_while_the_team_runs_holds_until_a_resume(lab):
    server = lab.start("server")
    lab.start("agent", "R1")
    follower = lab.start("agent", "R2")
    lab.wait(lambda: lab.speeds()["R2"] > 0.05, 90.0, "the follower driving in formation")
    follower.send_signal(signal.SIGKILL)
    lab.wait(lambda: lab.speeds()["R2"] == 0.0, 10.0, "the firmware's watchdog stopping the follower")
    again = lab.start("agent", "R2")
    lab.wait(lambda: _csv_has(lab, "R2", "joined a team already running"), 60.0, "the new agent saying it holds")
    assert lab.speeds()["R2"] == 0.0, "the restarted agent did not drive off by itself"
    lab.wait(lambda: "R2 holding while the group leader drives" in _text(server), 30.0, "the server reporting the hold")
    assert lab.speeds()["R2"] == 0.0 and again.poll() is None
    server.stdin.write("resume\n")
    server.stdin.flush()
    lab.wait(lambda: lab.speeds()["R2"] > 0.05, 30.0, "the follower moving after the operator's resume")


def test_a_follower_held_by_a_suspended_leader_agent_moves_again_only_on_a_resume(lab):
    server = lab.start("server")
    leader = lab.start("agent", "R1")
    lab.start("agent", "R2")
    lab.wait(lambda: lab.speeds()["R2"] > 0.05, 90.0, "the follower driving in formation")
    leader.send_signal(signal.SIGSTOP)
    try:
        lab.wait(lambda: _csv_has(lab, "R2", "holding until the group server's resume"), 30.0,
                 "the follower holding for its leader's missing postures")
    finally:
        leader.send_signal(signal.SIGCONT)
    # R2 says its leader's postures are back; or, suspended past lost_after_s, R1 made the server stop the group
    lab.wait(lambda: _csv_has(lab, "R2", "the leaders' postures are back") or "robot R1 back" in _text(server), 30.0,
             "the follower seeing its leader's postures again, and still holding")
    lab.wait(lambda: lab.speeds()["R2"] == 0.0, 30.0, "the holding follower braked to a standstill")
    server.stdin.write("resume\n")
    server.stdin.flush()
    lab.wait(lambda: lab.speeds()["R2"] > 0.05, 30.0, "the follower moving after the operator's resume")
    lab.wait(lambda: _states_after_hold(lab, "R2")[-1:] == ["running"], 30.0, "the follower's log after the resume")
    states = _states_after_hold(lab, "R2")
    assert set(states[:-1]) <= {"holding", "stopped"} and states[0] == "holding", \
        "from the hold until the resume, not one cycle ran"


def _states_after_hold(lab: Lab, robot: str) -> list[str]:
    """The robot's logged states from its first latched hold to its first cycle running after it."""
    (csv,) = lab.tmp.glob(f"out-agent-{robot}-*/*.csv")
    rows = list(DictReader(io.StringIO(csv.read_text())))
    first = next((i for i, r in enumerate(rows) if "until the group server's resume" in (r["reason"] or "")), len(rows))
    out = []
    for r in rows[first:]:
        out.append(r["state"])
        if r["state"] == "running":
            break
    return out


def _text(p: subprocess.Popen) -> str:
    return Path(p.log_path).read_text()


def _csv_has(lab: Lab, robot: str, text: str) -> bool:
    return any(text in p.read_text() for p in lab.tmp.glob(f"out-agent-{robot}-*/*.csv"))


def test_preflight_with_a_stale_configuration_refuses_to_start(lab):
    stale = lab.tmp / "stale.toml"
    stale.write_text(lab.cfg.read_text().replace("# lab layout test", "# lab layout test, edited"))
    server = lab.start("server")
    lab.start("agent", "R1")
    lab.start("agent", "R2", cfg=stale)
    host = socket.gethostname()
    want = f"not starting: R2 on {host}: its configuration file differs from the server's"
    lab.wait(lambda: want in _text(server), 90.0, "the server naming the stale configuration")
    assert f"R1 on {host}: its configuration file differs" not in _text(server)
    assert all(v == 0.0 for v in lab.speeds().values()), "nothing moved"
