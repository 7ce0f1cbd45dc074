"""Runtime parts: team view (staleness), agent cores, group server, schedule messages, run log, authorisation."""
from __future__ import annotations

import json
import math
import threading

import numpy as np
import pytest

from rhlf.control.law import P3DX_LIMITS
from rhlf.control.geometry import Pose
from rhlf.formation.leader import LeaderProgram, Segment
from rhlf.runtime.bus import InProcessBus, InProcessHub
from rhlf.runtime.cores import FollowerCore, LeaderCore
from rhlf.runtime.emulated import EmulatedTeam, TeamSettings
from rhlf.runtime.messages import Codec, Message, posture_body
from rhlf.runtime.runlog import COLUMNS, RunLog, read_run_csv
from rhlf.runtime.schedule_msg import schedule_from_dict, schedule_to_dict
from rhlf.runtime.server import Fix, GroupServer
from rhlf.runtime.team_state import TeamView
from rhlf.formation.graph import FormationError
from rhlf.formation.scenario import load_scenario

from test_client_helpers import wait_until

SWITCH = load_scenario("switch")
STOP = load_scenario("stop")


def _posture(robot, t, x=0.0, y=0.0, th=0.0, v=0.0, w=0.0, state="running", seq=1):
    return Message("posture", robot, seq, t, posture_body(robot, t, x, y, th, v, w, state))


# ------------------------------------------------------------------------------------------ team view

def test_team_view_staleness_and_down_states():
    view = TeamView(stale_after_s=0.5)
    assert view.problem(["R1"], 1.0) == "no posture of leader R1 yet"
    view.on_posture(_posture("R1", 1.0))
    assert view.problem(["R1"], 1.4) is None
    assert "is 0.60 s old (limit 0.5 s)" in view.problem(["R1"], 1.6)
    view.on_posture(_posture("R1", 1.5, state="stopped", seq=2))
    assert view.problem(["R1"], 1.5) == "leader R1 is stopped"
    view.on_status(Message("status", "R1", 3, 1.6, {"robot": "R1", "state": "running", "reason": ""}))
    assert view.problem(["R1"], 1.6) is None



def test_a_late_cycle_gives_a_pending_posture_the_grace_a_cycle_on_time_calls_it_stale():
    """Staleness on the reader's arrival clock: a follower's cycle starved for 0.3 s does not call its leader's
    posture stale while the posture that came meanwhile waits for its callback; on time, or after the grace, it
    does."""
    mono = [10.0]
    view = TeamView(stale_after_s=0.5, mono=lambda: mono[0])
    view.on_posture(_posture("R1", 1.0))
    mono[0] = 10.6
    assert "is 0.60 s old" in view.problem(["R1"], 1.6), "a cycle on time"
    view.on_posture(_posture("R1", 1.6, seq=2))
    mono[0] = 11.25
    assert view.problem(["R1"], 2.3, late_s=0.3) is None, "the stall explains the age: grace"
    mono[0] = 11.27
    view.on_posture(_posture("R1", 2.2, seq=3))            # the pending callback runs
    mono[0] = 11.35
    assert view.problem(["R1"], 2.4) is None
    mono[0] = 11.95
    assert view.problem(["R1"], 3.0, late_s=0.3) is None
    mono[0] = 12.05
    assert "is 0.78 s old" in view.problem(["R1"], 3.1), "nothing came in the grace: stale"

def test_team_view_ignores_old_and_duplicate_postures_and_extrapolates():
    view = TeamView(stale_after_s=0.5)
    view.on_posture(_posture("R1", 2.0, x=1.0, v=0.2, seq=5))
    view.on_posture(_posture("R1", 1.9, x=9.0, seq=6))       # older estimate, arrived late
    view.on_posture(_posture("R1", 2.0, x=9.0, seq=4))       # duplicate time, older sequence
    s = view.states_at(["R1"], 2.3)["R1"]
    assert s.pose.x == pytest.approx(1.0 + 0.2 * 0.3) and s.v == 0.2
    far = view.states_at(["R1"], 9.0)["R1"]                  # never beyond the stale limit
    assert far.pose.x == pytest.approx(1.0 + 0.2 * 0.5)


def test_wait_fresh_wakes_on_the_leaders_posture():
    view = TeamView(stale_after_s=0.5)
    view.on_posture(_posture("R1", 0.9))
    got = {}
    th = threading.Thread(target=lambda: got.setdefault("ok", view.wait_fresh(["R1"], 1.0, 10.0, on_time_s=0.15)))
    th.start()
    view.on_posture(_posture("R1", 1.0, seq=2))
    th.join(10.0)
    assert got["ok"] is True
    view.on_posture(_posture("R2", 0.5))                    # already late: do not wait for it
    assert view.wait_fresh(["R2"], 1.0, 10.0, on_time_s=0.15)


# ------------------------------------------------------------------------------------------ cores

def _team_at(t, **poses):
    view = TeamView(0.5)
    for i, (name, (x, y, th, v)) in enumerate(poses.items()):
        view.on_posture(_posture(name, t, x, y, th, v, seq=i + 1))
    return view


def test_follower_core_waits_holds_and_resumes():
    core = FollowerCore("R2", STOP.schedule, "constant", dt=0.1)
    view = _team_at(0.0, R1=(1.0, 0.0, 0.0, 0.15))
    d = core.decide(0.0, Pose(0.0, 0.5, 0.0), 0.0, 0.0, view)
    assert (d.state, d.v, d.w) == ("waiting", 0.0, 0.0) and "start" in d.reason
    core.t0 = 0.0
    d = core.decide(0.0, None, 0.0, 0.0, view)
    assert d.state == "waiting" and "not initialised" in d.reason
    d = core.decide(0.0, Pose(0.0, 0.5, 0.0), 0.0, 0.0, view)
    assert d.state == "running" and d.v != 0.0 and set(d.row) >= {"e_x", "e_y", "k_x", "x_d"}
    assert abs(d.v) <= P3DX_LIMITS.a_max * 0.1 + 1e-12        # ramps from standstill
    d = core.decide(0.8, Pose(0.0, 0.5, 0.0), 0.03, 0.0, view)
    assert (d.state, d.v, d.w, d.latch) == ("holding", 0.0, 0.0, False) and "posture of leader R1" in d.reason
    view.on_posture(_posture("R1", 1.7, 1.1, 0.0, 0.0, 0.15, seq=5))
    assert core.decide(1.7, Pose(0.0, 0.5, 0.0), 0.0, 0.0, view).state == "running", \
        "late by less than LATCH_AFTER_S (bus jitter): it goes on"
    d = core.decide(2.5, Pose(0.0, 0.5, 0.0), 0.03, 0.0, view)
    assert (d.state, d.latch) == ("holding", False)
    d = core.decide(3.5, Pose(0.0, 0.5, 0.0), 0.03, 0.0, view)
    assert d.latch and "holding until the group server's resume" in d.reason, "its leader's data went missing"
    for k, t in enumerate((3.6, 3.7, 5.0)):
        view.on_posture(_posture("R1", t, 1.1, 0.0, 0.0, 0.15, seq=9 + k))
        d = core.decide(t, Pose(0.0, 0.5, 0.0), 0.0, 0.0, view)
        assert (d.state, d.v, d.w, d.latch) == ("holding", 0.0, 0.0, False), "fresh postures do not end the hold"
        assert "the leaders' postures are back" in d.reason
    core.resume()
    d = core.decide(5.0, Pose(0.0, 0.5, 0.0), 0.0, 0.0, view)
    assert d.state == "running" and abs(d.v) <= P3DX_LIMITS.a_max * 0.1 + 1e-12, "restarts from the measured speed"
    core.stop("operator")
    assert core.decide(1.0, Pose(0.0, 0.5, 0.0), 0.0, 0.0, view).state == "stopped"
    core.resume()
    assert core.decide(0.9, Pose(0.0, 0.5, 0.0), 0.0, 0.0, view).state == "running"


def test_leader_core_program_teleop_and_end():
    prog = LeaderProgram((Segment(0.0, 2.0, 0.3, 0.1),))
    core = LeaderCore("R1", prog, P3DX_LIMITS, dt=0.1)
    assert core.decide(0.0, 0.0, 0.0).state == "waiting"
    core.t0 = 10.0
    d = core.decide(10.0, 0.0, 0.0)
    assert d.state == "running" and d.v == pytest.approx(0.03) and d.w == pytest.approx(0.1)
    for k in range(1, 20):
        d = core.decide(10.0 + 0.1 * k, d.v, d.w)
    assert d.v == pytest.approx(0.3)
    d = core.decide(12.05, 0.3, 0.1)
    assert d.state == "stopped" and "finished" in d.reason and d.v == 0.0
    tele = LeaderCore("R1", None, P3DX_LIMITS, dt=0.1, teleop_timeout_s=0.5)
    tele.t0 = 0.0
    d = tele.decide(0.0, 0, 0, mono=50.0)
    assert (d.state, d.reason, d.v) == ("holding", "waiting for the teleoperation stream", 0.0)
    tele.teleop(50.0, 0.02, -0.05)                            # arrival on the agent's monotonic clock
    d = tele.decide(0.1, 0, 0, mono=50.1)
    assert (d.v, d.w) == pytest.approx((0.02, -0.05)) and d.state == "running"
    d = tele.decide(0.2, 0.02, -0.05, mono=50.6)
    assert d.v == 0.0 and d.state == "holding" and "dead-man" in d.reason, \
        "a teleop stream silent for more than 0.5 s (the receiver's clock) stops the leader"
    d = tele.decide(99.0, 0, 0, mono=50.65)
    assert d.v == 0.0, "the sender's or team time does not revive a silent stream: only a new sample does"


# ------------------------------------------------------------------------------------------ server

class _Clock:
    def __init__(self):
        self.t = 0.0

    def now(self):
        return self.t



def test_the_server_refuses_a_resume_while_an_agent_reports_its_link_lost():
    """An agent whose link to its robot is down ignores a resume; the server says so instead of sending one
    that would leave that robot behind."""
    hub = InProcessHub()
    server = GroupServer("server", InProcessBus(hub), STOP.schedule, _Clock().now, preflight=False)
    robot_bus, spy = InProcessBus(hub), InProcessBus(hub)
    got = []
    spy.subscribe("command", got.append)

    def status(state, reason, seq):
        robot_bus.publish(Message("status", "R2", seq, 0.0, {"robot": "R2", "state": state, "reason": reason}))

    status("link_lost", "link lost: no SIP for 2.10 s", 1)
    (why,) = server.resume()
    assert why.startswith("R2: its agent's link to the robot is down (link lost: no SIP for 2.10 s)")
    assert not [m for m in got if m.body["action"] == "resume"], "no resume sent"
    status("stopped", "link back after a loss; waiting for a resume command", 2)
    assert server.resume() == []
    assert [m.body["action"] for m in got] == ["resume"]


def test_a_lost_leader_does_not_hide_the_teams_pause_and_a_joining_agent_is_told_it():
    """The group leader's agent dies while its last status said ``running``: the team's pause point is its
    followers' (not "the leader drives on"), and the repeated start tells it to a restarted agent, so that
    its rejoin time does not become the team's pause point."""
    hub, clock = InProcessHub(), _Clock()
    server = GroupServer("server", InProcessBus(hub), STOP.schedule, clock.now, lost_after_s=1.0, preflight=False)
    robot_bus, spy = InProcessBus(hub), InProcessBus(hub)
    starts = []
    spy.subscribe("command", lambda m: starts.append(m.body) if m.body["action"] == "start" else None)

    def status(robot, seq, state, **extra):
        robot_bus.publish(Message("status", robot, seq, clock.t, {"robot": robot, "state": state, "reason": "",
                                                                   **extra}))

    robot_bus.publish(_posture("R1", 0.0))
    robot_bus.publish(_posture("R2", 0.0))
    server.step()
    clock.t = 0.1
    server.step()                                           # the start (schedule time 0 at 0.1 s)
    status("R1", 1, "running")
    for k in range(2, 40):                                  # R1's agent dies at 0.1 s; R2 holds at 2.1 s
        clock.t = 0.1 * k
        robot_bus.publish(_posture("R2", clock.t, state="holding" if k > 21 else "running", seq=k))
        if k == 22:
            status("R2", 2, "holding", paused_at=2.1)
        server.step()
    assert "R1" in server.lost and server.group_stopped is not None
    assert server.paused_at() == pytest.approx(2.1), "the followers' pause, not the dead leader's 'running'"
    assert starts[-1]["paused_at"] == pytest.approx(2.1), "a restarted agent learns where the team paused"
    status("R1", 3, "holding", paused_at=starts[-1]["paused_at"])   # the restarted leader agent, held
    clock.t = 30.0
    assert server.resume() == []
    assert server.t0 == pytest.approx(30.0 - 2.1), "the schedule continues from the team's pause point"

def test_group_server_start_lost_and_group_stop():
    hub = InProcessHub()
    clock = _Clock()
    server = GroupServer("server", InProcessBus(hub), STOP.schedule, clock.now, lost_after_s=1.0,
                         camera_poll=lambda now: [Fix("R1", now - 0.2, 1.0, 0.0, 0.0, 0.01, 0.02),
                                                  Fix("intruder", now, 0, 0, 0)], preflight=False)
    robot_bus, spy = InProcessBus(hub), InProcessBus(hub)
    got = []
    spy.subscribe(None, got.append)
    server.step()
    kinds = [m.kind for m in got]
    assert kinds.count("fix") == 1 and "formation" in kinds and "start" not in str(got)
    assert server.waiting_for() == ["R1", "R2"], "nothing heard yet: the start waits for both"
    doc = next(m for m in got if m.kind == "formation").body["schedule"]
    assert schedule_from_dict(doc) == STOP.schedule
    robot_bus.publish(_posture("R1", 0.0))
    robot_bus.publish(_posture("R2", 0.0))
    robot_bus.publish(_posture("R9", 0.0))                    # not of this team: refused
    assert server.bus.stats.rejected == 1
    assert server.waiting_for() == []
    got.clear()
    clock.t = 0.1
    server.step()
    starts = [m for m in got if m.kind == "command" and m.body["action"] == "start"]
    assert starts and starts[0].body["t0"] == pytest.approx(0.1) and server.t0 == pytest.approx(0.1)
    for k in range(2, 14):
        clock.t = 0.1 * k
        robot_bus.publish(_posture("R1", clock.t, seq=k))
        server.step()
    assert server.lost == {"R2"} and server.lost_events[0][1] == "R2"
    team = [m for m in got if m.kind == "team"][-1].body
    assert team["lost"] == ["R2"] and set(team["postures"]) == {"R1", "R2"}
    robot_bus.publish(_posture("R2", clock.t, seq=99))
    server.step()
    assert server.lost == set() and server.lost_events[-1][2] == "back"
    got.clear()
    robot_bus.publish(Message("status", "R1", 100, clock.t, {"robot": "R1", "state": "exited", "reason": "killed"}))
    server.step()
    stops = [m for m in got if m.kind == "command" and m.body["action"] == "stop"]
    assert {m.body["target"] for m in stops} == {"R1", "*"} and "group leader R1 exited" in server.group_stopped
    got.clear()
    server.teleop(0.1, 0.0)
    server.group_stopped = None
    server.teleop(0.1, 0.0)
    server.step()
    server.step()
    tele = [m.body for m in got if m.kind == "command" and m.body["action"] == "teleop"]
    assert [b["v"] for b in tele] == [0.1], "one sample sent once (none while stopped), never latched and repeated"


def test_schedule_roundtrip_through_json():
    d = json.loads(json.dumps(schedule_to_dict(SWITCH.schedule)))
    assert schedule_from_dict(d) == SWITCH.schedule
    d["schedule"][1]["formation"] = "nowhere"
    with pytest.raises(FormationError, match="unknown formation"):
        schedule_from_dict(d)
    with pytest.raises(FormationError, match="malformed"):
        schedule_from_dict({"robots": ["R1"]})


# ------------------------------------------------------------------------------------------ run log

@pytest.mark.realtime
def test_run_log_is_flushed_by_its_timer_and_readable_while_running(tmp_path):
    path = tmp_path / "run.csv"
    log = RunLog(path, flush_every_s=0.05)
    log.write({"t": 0.0, "robot": "R2", "role": "follower", "state": "running", "e_x": 0.5})
    log.write({"t": 0.1, "robot": "R2", "role": "follower", "state": "holding", "reason": "a, b"})
    # no further row, no flush, no close: the timer puts them on the file
    assert wait_until(lambda: path.read_text().count("\n") == 3, 10)
    tracks = read_run_csv(path)                              # readable while the run goes on
    assert list(tracks["R2"].t) == [0.0, 0.1] and tracks["R2"]["reason"][1] == "a, b"
    assert math.isnan(tracks["R2"]["e_x"][1]) and tracks["R2"]["e_x"][0] == 0.5
    log.close()
    log.write({"t": 9.0, "robot": "R2"})                     # after close: ignored, no error
    assert path.read_text().splitlines()[0] == ",".join(COLUMNS) and log.rows == 2 and log.dropped == 0


@pytest.mark.realtime
def test_run_log_fsyncs_every_few_seconds_and_on_close(tmp_path, monkeypatch):
    import rhlf.runtime.runlog as runlog
    synced = []
    monkeypatch.setattr(runlog.os, "fsync", lambda fd: synced.append(fd))
    log = RunLog(tmp_path / "run.csv", flush_every_s=0.02, fsync_every_s=0.1)
    log.write({"t": 0.0, "robot": "R1"})
    assert wait_until(lambda: len(synced) >= 2, 10), "fsynced by the timer, rows or not"
    n = len(synced)
    log.close()
    assert len(synced) == n + 1, "and once more on close"


# ------------------------------------------------------------------------------------------ agents on the emulator

def test_agents_accept_orders_only_from_the_group_server(caplog):
    key = b"0123456789abcdef"
    hub = InProcessHub()
    factory = lambda name: InProcessBus(hub, codec=Codec(key))  # noqa: E731
    with EmulatedTeam(STOP, TeamSettings(gains="constant"), bus_factory=factory) as team:
        team.run(2.0)
        follower = team.agents["R2"]
        member = InProcessBus(hub, codec=Codec(key))
        outsider = InProcessBus(hub)
        before = follower.bus.stats.rejected
        ep = team.server.epoch
        member.publish(Message("command", "R1", 1, team.clock.now(), {"target": "*", "action": "stop", "epoch": ep}))
        outsider.publish(Message("command", "server", 1, team.clock.now(),
                                 {"target": "*", "action": "stop", "epoch": ep}))
        member.publish_raw("command", "server", b'{"v": 2, "kind": "command"}')
        bad = schedule_to_dict(STOP.schedule)
        bad["formations"]["column"]["R2"]["leader"] = "R7"
        member.publish(Message("formation", "server", 5, team.clock.now(), {"t0": 0.0, "schedule": bad}))
        assert follower.bus.stats.rejected == before + 4
        reasons = " ".join(follower.bus.stats.reasons)
        assert "only the group server" in reasons and "unsigned" in reasons and "unknown message version #" in reasons
        assert "unusable formation schedule" in reasons
        team.run(3.0)
        assert follower.state == "running" and follower.core.schedule == STOP.schedule
        member.publish(Message("command", "server", 10**6, team.clock.now(),
                               {"target": "R2", "action": "stop", "epoch": ep}))
        team.step()
        team.step()
        assert follower.state == "stopped" and team.agents["R1"].state == "running"


def test_team_without_camera_starts_from_the_initial_poses(tmp_path):
    with EmulatedTeam(STOP, TeamSettings(gains="constant")) as team:
        team.server.camera_poll, team.server.camera_required = None, False     # no camera
        for n, a in team.agents.items():
            a.initial_pose = STOP.robots[n]
        out = team.run(3.0)
        assert out.t_end == pytest.approx(3.0)
        est = team.agents["R2"].estimator.estimate()
        truth = team.emulator["R2"].true_pose
        assert math.hypot(est.x_m - truth[0], est.y_m - truth[1]) < 0.01


def test_lock_step_is_deterministic(tmp_path):
    rows = []
    for k in range(2):
        with RunLog(tmp_path / f"r{k}.csv") as log, EmulatedTeam(SWITCH, TeamSettings(gains="paper"), log) as team:
            team.run(6.0)
        tr = read_run_csv(tmp_path / f"r{k}.csv")
        rows.append(np.c_[tr["R3"]["x"], tr["R3"]["e_y"], tr["R3"]["v_cmd"], tr["R3"]["w_cmd"]])
    assert rows[0].shape == rows[1].shape and np.array_equal(rows[0], rows[1])


def test_operator_console_lines():
    import io
    from rhlf.runtime.lab import _operator_console

    hub = InProcessHub()
    clock = _Clock()
    server = GroupServer("server", InProcessBus(hub), STOP.schedule, clock.now)
    spy = InProcessBus(hub)
    got = []
    spy.subscribe("command", got.append)
    th = _operator_console(server, io.StringIO("0.2 -0.1\nnonsense words\nstop\nresume\n"), threading.Event(), True)
    th.join(5.0)
    actions = [(m.body["target"], m.body["action"]) for m in got]
    assert actions[0] == ("R1", "teleop") and ("*", "stop") in actions
    assert ("*", "resume") not in actions and server.group_stopped, "no resume while no agent passed its preflight"
    server.preflight = False
    got.clear()
    th = _operator_console(server, io.StringIO("resume\n0.2 -0.1\n"), threading.Event(), True)
    th.join(5.0)
    server.step()
    server.step()
    assert got[0].body["action"] == "resume" and server.group_stopped is None
    tele = [m.body for m in got if m.body["action"] == "teleop"]
    assert len(tele) == 1 and (tele[0]["v"], tele[0]["w"]) == (0.2, -0.1) and tele[0]["target"] == "R1", \
        "a typed line is one teleop sample: forwarded once, not latched and repeated"


def test_formation_change_from_the_server_is_adopted():
    from rhlf.formation.graph import Formation, Sbos, Schedule
    side = Formation("side", STOP.schedule.robots, "R1", {"R2": Sbos("R2", "R1", 1.0, math.pi / 2)})
    with EmulatedTeam(STOP, TeamSettings(gains="constant")) as team:
        team.run(2.0)
        team.server.schedule = Schedule.single(side)
        team.run(4.0)
        follower = team.agents["R2"]
        assert follower.core.schedule == team.server.schedule
        assert any("new formation schedule from server" in text for _, text in follower.events)
        assert follower.state == "running"
