"""The lab layout in real time: the robots on a TCP emulator (in this process, so their true speeds can be
watched), the group server and each agent a separate ``rhlf run`` process, the Zenoh bus on loopback.

Conditions are waited on with generous timeouts; nothing here asserts a speed goal (``benchmarks/`` measure
the stop times).
"""
from __future__ import annotations

import io
import os
import re
import signal
import socket
import subprocess
import sys
from csv import DictReader
from pathlib import Path

import pytest

pytest.importorskip("zenoh", reason="the lab layout needs the Zenoh bus (the 'team' extra)")

from aria_link.emulator import RobotSpec  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from lab_setup import LabProcesses, column_scenario  # noqa: E402

pytestmark = [pytest.mark.realtime, pytest.mark.skipif(os.name != "posix", reason="needs POSIX signals")]

SCENARIO = column_scenario([("R1", 1.0), ("R2", 0.0)], 120.0, 0.15, name="long-line")


class Lab(LabProcesses):
    """The emulator here, ``rhlf run`` processes for the roles (each its own output folder); every process is
    ended on exit."""

    def __init__(self, tmp_path: Path) -> None:
        super().__init__(tmp_path, [RobotSpec("amigo-sh", name="R1", pose=(1.0, 0.0, 0.0)),
                                    RobotSpec("p3dx-sh", name="R2", pose=(0.0, 0.0, 0.0))], SCENARIO, "faults")
        self.tmp = tmp_path

    def start(self, role: str, robot: str | None = None, cfg: Path | None = None) -> subprocess.Popen:
        n = len(self.procs)
        args = ["run", str(cfg or self.cfg), "--role", role, "--out", str(self.tmp / f"out-{role}-{robot or ''}-{n}")]
        if robot:
            args += ["--robot", robot, "-v"]
        p = super().start(*args, log_name=f"{role}-{robot or ''}-{n}.log")
        if role == "server":         # agents connect to its Zenoh router: start them once it listens
            self.wait(lambda: p.poll() is not None or self.listening(), 60.0, "the server's bus listening")
        return p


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



def test_a_restarted_leader_agent_holds_at_the_teams_pause_point_and_the_resume_continues_there(lab):
    server = lab.start("server")
    lab.start("agent", "R1")
    lab.start("agent", "R2")
    lab.wait(lambda: lab.speeds()["R2"] > 0.05, 90.0, "the follower driving in formation")
    lab.procs[1].send_signal(signal.SIGKILL)
    lab.wait(lambda: "stopping the group: group leader R1 lost" in _text(server), 30.0, "the server stopping the team")
    lab.wait(lambda: _paused_at(lab.procs[2], "R2") is not None, 30.0, "the follower saying where it paused")
    team_pause = _paused_at(lab.procs[2], "R2")
    again = lab.start("agent", "R1")
    lab.wait(lambda: "joined a team already running" in _text(again), 60.0, "the restarted leader agent holding")
    joined = float(re.search(r"joined a team already running at schedule time ([\d.]+) s", _text(again)).group(1))
    assert joined > team_pause + 2.0, "the leader rejoined well after the team paused"
    lab.wait(lambda: _paused_at(again, "R1") is not None, 30.0, "the restarted leader reporting its pause point")
    assert _paused_at(again, "R1") == pytest.approx(team_pause, abs=0.05), "the team's pause point, not its rejoin"
    lab.wait(lambda: "10 exchanges" in _text(again), 30.0, "the restarted agent's clock offset measured")
    server.stdin.write("resume\n")
    server.stdin.flush()
    lab.wait(lambda: "resume at schedule time" in _text(server), 30.0, "the server's resume")
    resumed = float(re.search(r"resume at schedule time ([\d.]+) s", _text(server)).group(1))
    assert resumed == pytest.approx(team_pause, abs=0.05), "the schedule continues where the team paused"
    lab.wait(lambda: lab.speeds()["R1"] > 0.05 and lab.speeds()["R2"] > 0.05, 30.0, "the team moving again")


def _paused_at(agent: subprocess.Popen, robot: str) -> float | None:
    """The schedule time at which the agent's log first says its robot paused."""
    m = re.search(rf"{robot} at [\d.]+ s: .*\(schedule paused at ([\d.]+) s\)", _text(agent))
    return float(m.group(1)) if m else None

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
    _wait_rejoined(lab, leader, "R1")
    server.stdin.write("resume\n")
    server.stdin.flush()
    lab.wait(lambda: lab.speeds()["R2"] > 0.05, 30.0, "the follower moving after the operator's resume")
    lab.wait(lambda: _states_after_hold(lab, "R2")[-1:] == ["running"], 30.0, "the follower's log after the resume")
    states = _states_after_hold(lab, "R2")
    assert set(states[:-1]) <= {"holding", "stopped"} and states[0] == "holding", \
        "from the hold until the resume, not one cycle ran"


def test_an_agent_suspended_and_continued_holds_rejoins_and_drives_after_the_one_resume(lab):
    """SIGSTOP of the follower's agent (its robot stopped by the firmware watchdog), then SIGCONT: the agent
    holds (it was out of touch for longer than server_timeout_s), its bus session carries its reports again,
    and the operator's one resume moves it."""
    server = lab.start("server")
    lab.start("agent", "R1")
    follower = lab.start("agent", "R2")
    lab.wait(lambda: lab.speeds()["R2"] > 0.05, 90.0, "the follower driving in formation")
    follower.send_signal(signal.SIGSTOP)
    try:
        lab.wait(lambda: lab.speeds()["R2"] == 0.0, 30.0, "the firmware's watchdog stopping the follower")
        lab.wait(lambda: "robot R2 lost" in _text(server), 30.0, "the server missing R2's postures")
    finally:
        follower.send_signal(signal.SIGCONT)
    lab.wait(lambda: "robot R2 back" in _text(server), 30.0, "R2's postures reaching the server again")
    _wait_rejoined(lab, follower, "R2")
    assert lab.speeds()["R2"] == 0.0, "the continued agent did not drive off by itself"
    server.stdin.write("resume\n")
    server.stdin.flush()
    lab.wait(lambda: lab.speeds()["R2"] > 0.05, 30.0, "the follower moving after the operator's one resume")


def _wait_rejoined(lab: Lab, agent: subprocess.Popen, robot: str) -> None:
    """Wait until a continued agent has said why it holds and, when it lost its robot's link meanwhile, the
    server has heard that the link is back (a resume before that is refused, with the reason)."""
    lab.wait(lambda: any(why in _text(agent) for why in ("late, suspended or starved", "link lost",
                                                         "no heartbeat from the group server")), 30.0,
             f"{robot}'s agent holding after it was continued")
    server = lab.procs[0]

    def link_back() -> bool:
        said = _text(server)
        lost = said.count(f"{robot} lost the link to its robot")
        return lost >= 1 and lost == said.count(f"{robot} has the link to its robot back")

    lab.wait(lambda: "link lost" not in _text(agent) or link_back(), 30.0, f"the server hearing {robot}'s link back")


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
    stale.write_text(lab.cfg.read_text().replace("# lab layout", "# lab layout, edited", 1))
    server = lab.start("server")
    lab.start("agent", "R1")
    lab.start("agent", "R2", cfg=stale)
    host = socket.gethostname()
    want = f"not starting: R2 on {host}: its configuration file differs from the server's"
    lab.wait(lambda: want in _text(server), 90.0, "the server naming the stale configuration")
    assert f"R1 on {host}: its configuration file differs" not in _text(server)
    assert all(v == 0.0 for v in lab.speeds().values()), "nothing moved"
