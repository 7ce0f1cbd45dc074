"""An agent's missed-SIP cycles run on its client's timer clock (``robot.timer``, monotonic): even with a robot
whose clock is a wall clock that steps, a step neither fakes a missed SIP nor hides one. Real time (the point is
a real clock)."""
from __future__ import annotations

import time

import pytest

from aria_link.client import Robot

from test_client_clocks import SteppedWallClock
from test_client_helpers import emulated, wait_until

pytestmark = pytest.mark.realtime


def test_a_stepped_wall_clock_neither_fakes_nor_hides_a_missed_sip():
    from rhlf.control.law import Limits
    from rhlf.formation.leader import LeaderProgram, Segment
    from rhlf.runtime.agent import AgentSettings, RobotAgent
    from rhlf.runtime.bus import InProcessBus, InProcessHub
    from rhlf.runtime.cores import LeaderCore

    wall = SteppedWallClock()
    with emulated("inproc") as (emu, er, _):
        # a SIP counts as missed 0.5 s after the last one (not 0.15 s: a loaded machine delays SIPs that much),
        # and the link goes stale only after 1 s (a stale link runs no cycles on the prediction)
        robot = Robot.connect(er.url, clock=wall, handle_signals=False, name="R1", stale_timeout=1.0)
        core = LeaderCore("R1", LeaderProgram((Segment(0.0, 100.0, 0.1, 0.0),)), Limits(v_max=0.3))
        settings = AgentSettings(control_in_reader=True, missed_sip_after_s=0.5)
        agent = RobotAgent("R1", robot, InProcessBus(InProcessHub()), core, settings)
        try:
            assert wait_until(lambda: agent.cycles >= 5, 10)
            # forward: the next SIPs come on time, however far the wall clock jumped
            wall.step(5.0)
            cycles = agent.cycles
            assert wait_until(lambda: agent.cycles >= cycles + 5, 10)
            assert agent.missed_sips == 0
            # back: SIPs stop, and the cycles on the prediction still start 0.5 s after the last one
            wall.step(-5.0)
            with emu.world.lock:
                er.firmware.next_sip_s = float("inf")
            assert wait_until(lambda: agent.missed_sips >= 1, 3.0)
        finally:
            agent.close()


def test_a_cycle_longer_than_the_missed_sip_wait_is_not_followed_by_a_cycle_on_the_prediction():
    """A cycle may take long (a loaded machine): the next SIP then waits in the link, not lost, and gets its own
    cycle; no cycle on the prediction runs in between (one cycle per SIP)."""
    from rhlf.control.law import Limits
    from rhlf.formation.leader import LeaderProgram, Segment
    from rhlf.runtime.agent import AgentSettings, RobotAgent
    from rhlf.runtime.bus import InProcessBus, InProcessHub
    from rhlf.runtime.cores import LeaderCore
    from rhlf.runtime.observer import RunObserver

    missed_after = 0.5           # not 0.15 s: a loaded machine delays SIPs that much
    sips: list[int] = []

    class SlowCycles(RunObserver):
        """Every fifth cycle takes three times the missed-SIP wait."""

        def cycle(self, agent, t_team, sip, estimate, decision, row) -> None:
            if sip.pose is not None:
                sips.append(sip.sip_count)
            if agent.cycles % 5 == 4:
                time.sleep(3 * missed_after)        # the slow cycle itself, not a wait for anything

    with emulated("inproc") as (emu, er, _):
        robot = Robot.connect(er.url, handle_signals=False, name="R1", stale_timeout=5.0)
        core = LeaderCore("R1", LeaderProgram((Segment(0.0, 100.0, 0.1, 0.0),)), Limits(v_max=0.3))
        settings = AgentSettings(control_in_reader=True, missed_sip_after_s=missed_after)
        agent = RobotAgent("R1", robot, InProcessBus(InProcessHub()), core, settings, observer=SlowCycles())
        try:
            assert wait_until(lambda: agent.cycles >= 12, 30)
        finally:
            agent.close()
    assert agent.missed_sips == 0, f"{agent.missed_sips} cycle(s) on the prediction though no SIP was lost"
    assert sips == list(range(sips[0], sips[0] + agent.cycles)), "one cycle per SIP, every SIP in turn"
