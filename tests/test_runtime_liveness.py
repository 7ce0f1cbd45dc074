"""Liveness of the group: heartbeats and holds, server epochs, replay protection, clock offsets, preflight.

The team tests run the emulated team in virtual lock-step (deterministic); the separate-process lab layout
in real time is in ``test_runtime_lab_faults.py``.
"""
from __future__ import annotations

import random

import numpy as np
import pytest

from rhlf.formation.scenario import load_scenario, scenario_from_dict
from rhlf.runtime.agent import CLOCK_PATIENCE
from rhlf.runtime.bus import InProcessBus, InProcessHub
from rhlf.runtime.emulated import EmulatedTeam, TeamSettings
from rhlf.runtime.liveness import ClockOffset, ServerWatch
from rhlf.runtime.messages import Codec, Message, MessageError
from rhlf.runtime.runlog import RunLog, read_run_csv
from rhlf.runtime.server import GroupServer

STOP = load_scenario("stop")
#: A leader that drives straight for 4 s, then turns; the follower changes formation at 6 s.
TURN = scenario_from_dict({
    "name": "turn", "dt": 0.1, "duration": 20.0, "bearing": "leader", "group_leader": "R1",
    "robots": {"R1": {"x": 1.0, "y": 0.0, "theta_deg": 0.0}, "R2": {"x": 0.0, "y": 0.0, "theta_deg": 0.0}},
    "leader": [{"t0": 0.0, "t1": 4.0, "v": 0.15, "w": 0.0}, {"t0": 4.0, "t1": 12.0, "v": 0.15, "w": 0.15}],
    "formations": {"column": {"R2": {"kind": "sbos", "leader": "R1", "l": 1.0, "psi_deg": 180.0}},
                   "side": {"R2": {"kind": "sbos", "leader": "R1", "l": 1.0, "psi_deg": 135.0}}},
    "schedule": [{"t": 0.0, "formation": "column"}, {"t": 6.0, "formation": "side"}],
    "phases": [{"name": "all", "t0": 0.0, "t1": 20.0}],
})


class _Clock:
    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def now(self) -> float:
        return self.t


def _hb(seq, t, epoch="e1", echo=None):
    return Message("heartbeat", "server", seq, t, {"epoch": epoch, "state": "running", "echo": echo or {},
                                                  "config_hash": "", "code_version": ""})


def _cmd(seq, t, action="resume", epoch="e1", **fields):
    return Message("command", "server", seq, t, {"target": "*", "action": action, "epoch": epoch, **fields})


# ------------------------------------------------------------------------------------------ units

def test_messages_of_the_liveness_kinds_are_validated():
    c = Codec()
    for body, reason in (({"state": "running"}, "heartbeat message: body.epoch: must be an id"),
                         ({"epoch": "e1", "state": "asleep"}, "body.state: must be one of"),
                         ({"epoch": "e1", "state": "running", "echo": {"R2": [1.0]}}, "body.echo['R2']: must be [t1, t2]")):
        with pytest.raises(MessageError) as err:
            c.encode(Message("heartbeat", "server", 1, 0.0, body))
        assert reason in str(err.value)
    with pytest.raises(MessageError, match=r"^command message: body\.epoch: "):
        c.encode(Message("command", "server", 1, 0.0, {"target": "*", "action": "stop"}))
    with pytest.raises(MessageError, match=r"^preflight message: body\.ok: must be true or false"):
        c.encode(Message("preflight", "R2", 1, 0.0, {"robot": "R2", "machine": "pc2"}))


def test_clock_offset_is_measured_both_ways_and_bounded_by_half_the_delay():
    rng = random.Random(7)
    off = ClockOffset()
    t_agent, true_offset = 100.0, 0.05                       # the server's clock is 50 ms ahead
    for _ in range(200):
        up, down, turn = rng.uniform(0.0005, 0.3), rng.uniform(0.0005, 0.3), rng.uniform(0.0, 0.1)
        t1 = t_agent
        off.probe_sent(t1)
        t2 = t1 + up + true_offset
        t3 = t2 + turn
        t4 = t3 + down - true_offset
        assert off.reply(t1, t2, t3, t4) is not None
        assert off.reply(t1, t2, t3, t4) is None, "an echo is used once"
        t_agent = t4 + 0.05
    best = off.best()
    assert abs(best.offset_s - true_offset) <= best.delay_s / 2 + 1e-12
    assert best.delay_s < 0.1, "the least-delay exchange of the window is taken, not the average"
    quiet = ClockOffset()
    for k in range(20):                                     # a quiet network: 1 ms either way
        quiet.probe_sent(float(k))
        quiet.reply(float(k), k + 0.001 + true_offset, k + 0.002 + true_offset, k + 0.003)
    assert quiet.offset_s == pytest.approx(true_offset, abs=1e-9)
    assert quiet.reply(99.0, 1, 2, 3) is None, "not a probe of this agent"


def test_replayed_or_foreign_commands_and_epochs_are_refused_with_reasons():
    mono, team = _Clock(), _Clock(1000.0)
    w = ServerWatch(0.5, 1.0, mono.now, team.now)
    assert "before any heartbeat" in w.command(_cmd(1, 1000.0))
    assert w.heartbeat(_hb(1, 1000.0), holding=False) is None and w.epoch == "e1"
    assert w.command(_cmd(5, 1000.0)) is None
    assert "replayed" in w.command(_cmd(5, 1000.0)), "the same resume again"
    assert "replayed" in w.command(_cmd(4, 1000.1))
    assert "time stamp is -2.00 s" in w.command(_cmd(6, 998.0)), "a fresh sequence number but an old stamp"
    assert w.command(_cmd(6, 1000.2)) is None
    assert "old or replayed" in w.heartbeat(_hb(1, 1000.0), holding=False)
    assert "only while holding" in w.heartbeat(_hb(1, 1000.0, epoch="e2"), holding=False)
    assert "time stamp is -5.00 s" in w.heartbeat(_hb(9, 995.0, epoch="e2"), holding=True)
    assert w.epoch == "e1"
    assert w.heartbeat(_hb(1, 1000.3, epoch="e2"), holding=True) is None and w.epoch == "e2"
    assert "server in force is epoch e2" in w.command(_cmd(7, 1000.3, epoch="e1"))
    assert w.command(_cmd(1, 1000.3, epoch="e2")) is None, "sequence numbers count from the new epoch"


def test_300_ms_of_bus_jitter_gives_no_false_hold_in_5_minutes_and_silence_is_caught():
    """Heartbeats every 0.1 s, each delayed by 0-300 ms (so also reordered), for 5 minutes of time."""
    rng = random.Random(3)
    mono = _Clock()
    w = ServerWatch(0.5, 1.0, mono.now, mono.now)
    arrivals = sorted((0.1 * k + rng.uniform(0.0, 0.3), k) for k in range(3000))
    holds, i, last = 0, 0, 0.0
    for step in range(30_000 + 100):                      # check every 10 ms
        mono.t = 0.01 * step
        while i < len(arrivals) and arrivals[i][0] <= mono.t:
            if w.heartbeat(_hb(arrivals[i][1], mono.t), holding=False) is None:
                last = mono.t
            i += 1
        if mono.t < 300.0 and w.lost() is not None:
            holds += 1
    assert holds == 0 and w.heartbeats > 2000
    mono.t = last + 0.49
    assert w.lost() is None
    mono.t = last + 0.51
    assert "no heartbeat from the group server for 0.51 s" in w.lost(), "silent for longer than the timeout"


def _watch_after_heartbeat():
    mono = _Clock(10.0)
    w = ServerWatch(0.5, 1.0, mono.now, mono.now)
    assert w.heartbeat(_hb(1, 10.0), holding=False) is None
    return w, mono


def test_a_check_that_ran_late_waits_the_grace_for_a_pending_heartbeat_and_then_holds():
    """The agent's check was starved for 0.3 s (due at 10.35 s, ran at 10.65 s): the heartbeat that came
    meanwhile is still waiting for its callback. It is given the grace; a real silence is still held within
    the timeout, the stall and the grace."""
    w, mono = _watch_after_heartbeat()
    mono.t = 10.65
    assert w.lost(late_s=0.3) is None, "the stall explains the silence: no hold yet"
    mono.t = 10.66
    assert w.heartbeat(_hb(2, 10.2), holding=False) is None       # the pending callback runs
    mono.t = 10.75
    assert w.lost() is None, "the heartbeat arrived in the grace: no hold"
    # the same stall when the server really went silent
    w, mono = _watch_after_heartbeat()
    mono.t = 10.65
    assert w.lost(late_s=0.3) is None
    mono.t = 10.70
    assert w.lost() is None, "still in the grace"
    mono.t = 10.75
    assert "for 0.75 s (server_timeout_s 0.5 s)" in w.lost(), "no heartbeat in the grace: lost"


def test_a_check_on_time_a_long_stall_or_a_silence_older_than_the_stall_hold_at_once():
    w, mono = _watch_after_heartbeat()
    mono.t = 10.55
    assert "for 0.55 s" in w.lost(), "a check on time holds at once"
    w, mono = _watch_after_heartbeat()
    mono.t = 13.0
    assert "ran 2.90 s late" in w.lost(late_s=2.9), "a process frozen longer than the timeout holds at once"
    assert w.heartbeat(_hb(2, 10.1), holding=False) is None, "an old heartbeat, queued while it was frozen"
    assert "ran 2.90 s late" in w.lost(late_s=2.9), "the queued heartbeats do not excuse the stall"
    w, mono = _watch_after_heartbeat()
    mono.t = 10.8
    assert "for 0.80 s" in w.lost(late_s=0.1), "silent beyond the timeout before the stall began"
    w, mono = _watch_after_heartbeat()
    mono.t = 10.6
    assert w.lost(late_s=0.2) is None
    mono.t = 10.65
    assert w.lost(late_s=0.2) is None, "a second late check in the grace does not extend it"
    mono.t = 10.7
    assert w.lost(late_s=0.2) is not None


def test_a_heartbeat_ending_a_silence_beyond_the_timeout_and_the_grace_is_a_loss():
    """The agent was stopped in the middle of a cycle and continued: its next check is on time, and the
    heartbeats queued meanwhile could hide the stall, so the first of them says the silence was a loss."""
    w, mono = _watch_after_heartbeat()
    mono.t = 10.58
    assert w.gap_lost() is None, "within the timeout and the grace: the check's rule decides"
    mono.t = 12.3
    assert w.gap_lost() == "no heartbeat from the group server for 2.30 s (server_timeout_s 0.5 s)"

@pytest.mark.parametrize("step_s", [0.1, 0.025])
def test_the_server_heartbeats_every_period_when_its_loop_wakes_late_by_varying_amounts(step_s):
    """A server loop stepping every ``step_s``, each step woken 0-20 ms late: a heartbeat in every step of a
    loop at the period (never a gap of two periods), and one per period of a faster loop."""
    rng = random.Random(5)
    mono = _Clock()
    hub = InProcessHub()
    server = GroupServer("server", InProcessBus(hub), STOP.schedule, mono.now, heartbeat_period_s=0.1)
    sent: list[float] = []
    listener = InProcessBus(hub)
    listener.subscribe("heartbeat", lambda m: sent.append(mono.t) if m.body["target"] == "R1" else None)
    steps = int(60.0 / step_s)
    for k in range(steps):
        mono.t = k * step_s + rng.uniform(0.0, 0.02)
        server.step()
    if step_s == 0.1:
        assert len(sent) == steps, "a heartbeat in every step: never a gap of two periods"
    else:
        assert np.diff(sent).max() < 0.1 + step_s + 0.02, "at most a step and its lateness past the period"
        assert len(sent) == pytest.approx(60.0 / 0.1, abs=2), "one per period, not one per step"


# ------------------------------------------------------------------------------------------ the team

def _run_until(team, cond, max_s, server=None):
    """Step the lock-step until cond() (virtual time), stepping an extra ``server`` too; returns the time."""
    t_end = team.clock.now() + max_s
    while not cond():
        if team.clock.now() > t_end:
            raise AssertionError(f"condition not met within {max_s} s")
        if server is not None:
            server.step()
        team.step()
    return team.clock.now()


def test_a_silent_server_stops_every_robot_the_leader_included_until_a_resume():
    with EmulatedTeam(load_scenario("switch"), TeamSettings(gains="constant")) as team:
        team.run(3.0)
        assert all(a.state == "running" for a in team.agents.values())
        t_kill = team.clock.now()
        team.kill_server()
        t_hold = _run_until(team, lambda: all(a.state == "holding" for a in team.agents.values()), 2.0)
        assert t_hold - t_kill <= 0.5 + 0.2, "held within server_timeout_s and a cycle"
        for a in team.agents.values():
            assert "no heartbeat from the group server" in a.reason and a.paused_at == pytest.approx(3.0, abs=0.7)
        _run_until(team, lambda: team.clock.now() > t_hold + 5.0, 6.0)
        speeds = team.emulator.true_velocities()
        assert all(abs(v) < 1e-9 and abs(w) < 1e-9 for v, w in speeds.values()), speeds
        assert all(a.state == "holding" for a in team.agents.values()), "never resumes by itself"


def test_a_restarted_server_is_obeyed_only_after_its_epoch_is_accepted_while_holding(caplog):
    with EmulatedTeam(STOP, TeamSettings(gains="constant")) as team:
        team.run(2.0)
        # a second server appears while the first one is alive: the running team ignores it
        intruder = GroupServer("server", InProcessBus(team.hub), STOP.schedule, team.clock.now, epoch="b" * 16)
        intruder.step()
        intruder.stop_group("a second server")
        team.step()
        logged = " ".join(r.getMessage() for r in caplog.records)
        assert "R2: heartbeat of a new server epoch" in logged and "accepted only while holding" in logged
        assert "R2: command of epoch bbbbbbbbbbbbbbbb, but the server in force is epoch" in logged
        assert all(a.state == "running" for a in team.agents.values()) and all(
            a.watch.epoch == team.server.epoch for a in team.agents.values())
        old_epoch = team.server.epoch
        team.kill_server()
        _run_until(team, lambda: all(a.state == "holding" for a in team.agents.values()), 2.0)
        new = team.restart_server(epoch="c" * 16)
        _run_until(team, lambda: all(a.watch.epoch == "c" * 16 for a in team.agents.values()), 1.0)
        assert all(any(f"epoch {'c' * 16} (was {old_epoch})" in x for _, x in a.events) for a in team.agents.values())
        _run_until(team, lambda: not new.preflight_problems() and new.paused_at() is not None, 3.0)
        for _ in range(20):
            team.step()
        assert new.t0 is None and all(a.state == "holding" for a in team.agents.values()), \
            "the restarted server found the team holding and does not start it again by itself"
        assert new.resume() == []
        _run_until(team, lambda: all(a.state == "running" for a in team.agents.values()), 1.0)


def test_a_resume_after_a_10_s_hold_continues_the_schedule_where_it_paused(tmp_path):
    with RunLog(tmp_path / "run.csv") as log, EmulatedTeam(TURN, TeamSettings(gains="constant"), log) as team:
        leader, follower = team.agents["R1"], team.agents["R2"]
        team.run(3.0)
        team.kill_server()
        _run_until(team, lambda: leader.state == "holding" and follower.state == "holding", 2.0)
        paused = leader.paused_at
        t_hold = team.clock.now()
        _run_until(team, lambda: team.clock.now() >= t_hold + 10.0, 11.0)
        server = team.restart_server()
        _run_until(team, lambda: not server.preflight_problems() and server.paused_at() is not None, 3.0)
        assert server.paused_at() == pytest.approx(paused)
        t_resume = team.clock.now()
        assert server.resume() == []
        team.step()
        assert team.clock.now() - leader.core.t0 == pytest.approx(paused + 0.1, abs=0.11)
        v_cmd = []
        for _ in range(15):
            team.step()
            v_cmd.append(team.emulator["R1"].body.v)
        assert v_cmd[0] < 0.05 and max(v_cmd) == pytest.approx(0.15, abs=0.01), "the leader ramps in"
        t_switch = _run_until(team, lambda: any("side" in x for _, x in follower.events) or
                              follower.core.controller.schedule.formation_at(
                                  team.clock.now() - follower.core.t0).name == "side", 10.0)
        assert t_switch - t_resume == pytest.approx(6.0 - paused, abs=0.3), \
            "the formation switch comes at its schedule time after the pause, not at once"
    tracks = read_run_csv(tmp_path / "run.csv")
    for name in ("R1", "R2"):
        assert np.all(np.diff(tracks[name].t) >= 0), "schedule time in the log never runs backwards"
    r1 = tracks["R1"]
    during = np.isclose(r1.t, paused)
    assert during.sum() >= 100 and set(r1["state"][during]) >= {"holding"}, "the 10 s hold at one schedule time"
    turning = r1.t > 4.3
    assert np.all(np.abs(r1["w_cmd"][(r1.t > paused + 0.2) & (r1.t < 3.9)]) < 1e-9) and \
        np.any(r1["w_cmd"][turning] > 0.1), "the leader's program went on from where it paused"


def test_a_captured_resume_sent_again_is_refused(caplog):
    captured = []
    with EmulatedTeam(STOP, TeamSettings(gains="constant")) as team:
        team.hub.drop = lambda key, data: (b'"action":"resume"' in data and captured.append((key, data))) and False
        team.run(2.0)
        team.server.stop_group("operator's stop")
        _run_until(team, lambda: all(a.state == "stopped" for a in team.agents.values()), 1.0)
        frozen = [team.server.schedule_time() for _ in range(30) if team.step()]
        assert frozen == [pytest.approx(team.agents["R1"].paused_at)] * 30, "the run's schedule time stands still"
        assert team.server.resume() == []
        _run_until(team, lambda: all(a.state == "running" for a in team.agents.values()), 1.0)
        assert len(captured) == 1
        team.server.stop_group("operator's stop")
        _run_until(team, lambda: all(a.state == "stopped" for a in team.agents.values()), 1.0)
        key, data = captured[0]
        team.hub.send(key, data, team.server.bus.prefix)          # the captured, correctly signed resume again
        for _ in range(10):
            team.step()
        assert all(a.state == "stopped" for a in team.agents.values())
    assert any("the team is holding at schedule time 2.0 s (R1 stopped: stop command from server; R2 stopped: "
               "stop command from server); 'resume' continues it" in r.getMessage() for r in caplog.records)
    for name in ("R1", "R2"):
        assert any(f"{name}: resume command seq" in r.getMessage() and "replayed or old" in r.getMessage()
                   for r in caplog.records), "refused, and logged with the reason"


# ------------------------------------------------------------------------------------------ preflight

def _refused(team, duration=1.5):
    with pytest.raises(RuntimeError, match="did not start") as err:
        team.run(3.0, max_start_s=duration)
    assert team.server.t0 is None and all(a.core.t0 is None for a in team.agents.values())
    speeds = team.emulator.true_velocities()
    assert all(v == 0.0 for v, _ in speeds.values()), "nothing moved"
    return str(err.value)


def test_preflight_refuses_a_50_ms_clock_offset_and_corrects_a_small_one():
    with EmulatedTeam(STOP, TeamSettings(gains="constant")) as team:
        team.server.now = lambda: team.clock.now() + 0.05       # the server's machine is 50 ms ahead
        why = _refused(team)
        machine = team.agents["R1"].settings.machine
        for r in ("R1", "R2"):
            assert f"{r} on {machine}: clock +50.0 ms off the server's (± 0.0 ms, limit 10 ms" in why
        assert "synchronise the clocks with chrony" in why
    with EmulatedTeam(STOP, TeamSettings(gains="constant", max_clock_offset_s=0.1)) as team:
        team.server.now = lambda: team.clock.now() + 0.05
        team.run(8.0)
        follower = team.agents["R2"]
        assert follower.clock_offset.offset_s == pytest.approx(0.05, abs=1e-9)
        assert team.server.t0 is not None and follower.state == "running"
        assert follower.team.posture("R1").t_pose == pytest.approx(team.clock.now() + 0.05, abs=0.11), \
            "postures are stamped in team time (the server's), corrected by the measured offset"


def _exchanges(agent, offset, up, down, n=CLOCK_PATIENCE):
    """n clock exchanges of ``agent`` (a fresh filter) with the server's clock ``offset`` s ahead, each way's delay
    (s) drawn by ``up()`` (agent to server) and ``down()`` (server to agent), 0.1 s apart; the clock problems."""
    agent.clock_offset = ClockOffset()
    t = 10.0
    for _ in range(n):
        agent.clock_offset.probe_sent(t)
        t2 = t + up() + offset
        t3 = t2 + 0.0005                                  # the server's turnaround
        agent.clock_offset.reply(t, t2, t3, t3 - offset + down())
        t += 0.1
    return [p for p in agent.preflight_problems() if "clock" in p]


def test_the_clock_check_refuses_only_what_the_exchange_proves(caplog):
    with EmulatedTeam(STOP, TeamSettings(gains="constant")) as team:
        team.run(1.0)
        agent = team.agents["R2"]

        def measured(offset, delay, n=1):
            return _exchanges(agent, offset, lambda: delay / 2, lambda: delay / 2, n)

        assert measured(0.05, 0.0) and measured(0.2, 0.2), "beyond the limit by more than the asymmetry allows"
        assert measured(0.008, 0.001) == []
        slow = measured(0.05, 0.2)
        assert len(slow) == 1 and "not known to 10 ms yet (+50.0 ± 100.0 ms from the quickest exchange so far" in \
            slow[0], "one slow exchange proves nothing: the preflight measures on"
        assert measured(0.05, 0.2, CLOCK_PATIENCE) == [], "a bus this slow in every exchange: left to chrony"
    assert any("too slow to check it to 10 ms; trusting chrony" in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize("jitter", [(0.03, 0.07), (0.0, 0.3)], ids=["30-70ms", "0-300ms"])
@pytest.mark.parametrize("leg", ["down", "up"])
def test_the_clock_check_passes_synchronised_clocks_under_one_way_jitter_and_refuses_50_ms(jitter, leg, caplog):
    """One leg of the exchange jittered (its delay drawn from ``jitter``), the other quick (0.5 ms): the quickest
    exchange's offset is off by half its round trip at most, so synchronised clocks pass and 50 ms is refused."""
    rng = random.Random(11)

    def jittered():
        return rng.uniform(*jitter)

    def quick():
        return 0.0005

    legs = (jittered, quick) if leg == "up" else (quick, jittered)
    with EmulatedTeam(STOP, TeamSettings(gains="constant")) as team:
        team.run(1.0)
        agent = team.agents["R2"]
        assert _exchanges(agent, 0.0, *legs) == []
        assert abs(agent.clock_offset.offset_s) <= agent.clock_offset.best().bound_s + 1e-12
        refused = _exchanges(agent, 0.05, *legs)
        assert len(refused) == 1 and "clock +" in refused[0] and "ms off the server's" in refused[0], refused
        assert "synchronise the clocks with chrony" in refused[0]


def test_preflight_refuses_a_configuration_differing_from_the_servers():
    with EmulatedTeam(STOP, TeamSettings(gains="constant")) as team:
        team.server.config_hash = "0" * 64
        why = _refused(team)
        assert why.count("configuration file differs from the server's") == 2
        assert "copy the server's file to" in why and "R2 on " in why


def test_preflight_refuses_a_low_battery_and_a_low_battery_stops_the_running_team():
    with EmulatedTeam(STOP, TeamSettings(gains="constant")) as team:
        team.emulator["R2"].firmware.settings.battery_v = 10.6
        why = _refused(team)
        assert "R2 on " in why and "battery 10.6 V, at or under the robot's low-battery level 11.0 V: charge or " \
                                   "swap the battery" in why and "R1 on" not in why
    with EmulatedTeam(STOP, TeamSettings(gains="constant")) as team:
        team.run(2.0)
        team.emulator["R2"].firmware.settings.battery_v = 10.6
        t_low = team.clock.now()
        _run_until(team, lambda: team.server.group_stopped is not None, 3.0)
        assert "R2: battery 10.6 V under the robot's low-battery level 11.0 V" in team.server.group_stopped
        assert team.clock.now() - t_low == pytest.approx(1.0, abs=0.35), "after battery_low_for_s"
        _run_until(team, lambda: all(a.state == "stopped" for a in team.agents.values()), 1.0)
        assert team.server.resume(), "no resume while the battery is low"


def test_teleoperation_is_a_stream_with_a_dead_man():
    with EmulatedTeam(STOP, TeamSettings(gains="constant", teleop=True)) as team:
        team.run(1.0)
        leader = team.agents["R1"]
        assert leader.state == "holding" and "waiting for the teleoperation stream" in leader.reason
        for _ in range(20):                         # a 10 Hz stream
            team.server.teleop(0.2, 0.0)
            team.step()
        assert leader.state == "running" and team.emulator["R1"].body.v == pytest.approx(0.2, abs=0.01)
        t_silent = team.clock.now()
        _run_until(team, lambda: leader.state == "holding", 1.0)
        assert team.clock.now() - t_silent <= 0.5 + 0.2 and "dead-man" in leader.reason
        _run_until(team, lambda: team.emulator["R1"].body.v == 0.0, 2.0)


def test_liveness_keys_of_the_lab_configuration(tmp_path):
    from pathlib import Path

    from rhlf.runtime.config import ConfigError, lab_config_from_dict, load_lab_config

    base = {"team": {"name": "t"}, "scenario": {"file": "stop"}, "camera": {"source": "none"},
            "robots": {"R1": {"port": "emu://R1"}, "R2": {"port": "emu://R2"}}}
    cfg = lab_config_from_dict(base)
    assert (cfg.server_timeout_s, cfg.heartbeat_period_s, cfg.command_window_s, cfg.max_clock_offset_s,
            cfg.teleop_timeout_s, cfg.resume_ramp_s) == (0.5, 0.1, 1.0, 0.01, 0.5, 1.0)
    for team, reason in (({"heartbeat_period_s": 0.25}, "team.heartbeat_period_s: must be at most 0.2 s"),
                         ({"server_timeout_s": 0.15}, "team.server_timeout_s: must be at least two heartbeat"),
                         ({"max_clock_offset_s": 0}, "team.max_clock_offset_s: must be > 0")):
        with pytest.raises(ConfigError) as err:
            lab_config_from_dict({**base, "team": {"name": "t", **team}})
        assert reason in str(err.value)
    example = Path(__file__).resolve().parent.parent / "examples" / "lab-tcp-emulator.toml"
    edited = tmp_path / "edited.toml"
    edited.write_text(example.read_text() + "\n# an edit\n")
    a, b = load_lab_config(example), load_lab_config(edited)
    assert a.scenario == b.scenario and a.config_hash != b.config_hash, "the file's bytes, comments included"


def test_a_normal_start_logs_no_preflight_warning_but_a_missing_server_is_reported(caplog):
    with EmulatedTeam(STOP, TeamSettings(gains="constant")) as team:
        team.run(3.0)
        assert team.server.t0 is not None
        assert not [r for r in caplog.records if "preflight" in r.getMessage()], \
            "the first seconds' not-yet-measured clock offset is no warning: the server was just started too"
        agent = team.agents["R2"]
        waiting = [f"R2 on {agent.settings.machine}: clock offset to the group server not measured yet: is the "
                   "server running, on the same bus?"]
        agent._warn_preflight(waiting, agent._created_mono + 1.0)
        assert not [r for r in caplog.records if "preflight" in r.getMessage()]
        agent._warn_preflight(waiting, agent._created_mono + 3.5)
        warned = [r.getMessage() for r in caplog.records if "preflight" in r.getMessage()]
        assert warned == [f"R2: preflight: {waiting[0]}"], "still waiting after the grace time: said once"
        agent._warn_preflight(waiting, agent._created_mono + 4.5)
        assert len([r for r in caplog.records if "preflight" in r.getMessage()]) == 1
