"""A step of the wall clock changes no timer of a real-time run: +5 s trips none (no link loss, no missed-SIP
cycle, no hold), -5 s holds none off (a leader gone silent still makes its follower hold at once). The wall
clock is stepped by replacing ``time.time`` in this process while a team runs against a real-time TCP
emulator."""
from __future__ import annotations

import threading
import time

import pytest

from rhlf.runtime import lab
from rhlf.runtime.bus import InProcessHub
from rhlf.runtime.config import load_lab_config

from test_client_helpers import wait_until
from test_runtime_signals import driving, lab_config, tcp_robots

pytestmark = pytest.mark.realtime


class SteppableWall:
    """``time.time`` plus a step (s) the test sets."""

    def __init__(self) -> None:
        self.step = 0.0
        self._real = time.time

    def __call__(self) -> float:
        return self._real() + self.step


@pytest.fixture
def team(tmp_path, monkeypatch):
    """A whole team (server and three agents in a thread here) on TCP robots; yields (emulator, hub, wall)."""
    hubs: list[InProcessHub] = []

    class Hub(InProcessHub):
        def __init__(self) -> None:
            super().__init__()
            hubs.append(self)

    monkeypatch.setattr(lab, "InProcessHub", Hub)
    wall = SteppableWall()
    monkeypatch.setattr(time, "time", wall)
    with tcp_robots() as emu:
        cfg = load_lab_config(lab_config(tmp_path, emu, "inprocess"))
        stop = threading.Event()
        runner = threading.Thread(target=lab.run_lab, args=(cfg, "all"), daemon=True,
                                  kwargs={"out_dir": tmp_path / "out", "duration_s": 120.0, "stop": stop})
        runner.start()
        try:
            assert wait_until(lambda: driving(emu["R1"]) and driving(emu["R2"]), 60), "the team is under way"
            yield emu, hubs[0], wall
        finally:
            stop.set()
            runner.join(30)
    assert not runner.is_alive()


def _vel_commands(robot) -> int:
    return sum(1 for c in robot.commands if c.name == "VEL")


def test_a_wall_clock_stepped_forward_trips_no_timer(team):
    emu, hub, wall = team
    before = {r.name: _vel_commands(r) for r in emu.robots}
    wall.step = 5.0
    assert wait_until(lambda: all(_vel_commands(r) >= before[r.name] + 20 for r in emu.robots), 30), \
        "about two seconds of commands to every robot after the step"
    for r in emu.robots:
        assert r.firmware.stats.opens == 1 and r.firmware.state == "open", f"{r.name}: no link loss, no reconnect"
        assert r.firmware.stats.watchdog_trips == 0
    assert driving(emu["R1"]) and driving(emu["R2"]), "nothing held or stopped"


def test_a_wall_clock_stepped_back_holds_no_timer_off(team):
    emu, hub, wall = team
    wall.step = -5.0
    hub.drop = lambda key, data: key.endswith("/robot/R1/posture")      # the leader goes silent (no word why)
    t0 = time.monotonic()
    assert wait_until(lambda: emu["R2"].true_velocity == (0.0, 0.0), 10), "R2 holds without its leader"
    # R2's staleness timer fired on the monotonic clock: well before the 5 s the step would have added
    assert time.monotonic() - t0 < 4.0
    assert driving(emu["R1"]), "the leader itself goes on"
