"""The team bus's key space: a follower hears its leaders and what is addressed to it, nothing of the rest."""
from __future__ import annotations

import math

import pytest

from rhlf.formation.graph import Formation, Sbos, Schedule, ScheduleEntry
from rhlf.formation.scenario import load_scenario
from rhlf.runtime.bus import InProcessBus, InProcessHub
from rhlf.runtime.bus_keys import agent_interest, key_of, kind_of_key, leaders_over, matches, server_interest
from rhlf.runtime.emulated import EmulatedTeam, TeamSettings
from rhlf.runtime.messages import Message, fix_body, posture_body

P = "rhlf/t"


def _posture(robot: str, seq: int = 1) -> Message:
    return Message("posture", robot, seq, 1.0, posture_body(robot, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0))


def _heartbeat(target: str | None, seq: int = 1) -> Message:
    body = {"epoch": "e1", "state": "running", "echo": {}}
    return Message("heartbeat", "server", seq, 1.0, body if target is None else {"target": target, **body})


def _command(target: str, seq: int = 1) -> Message:
    return Message("command", "server", seq, 1.0, {"target": target, "action": "stop", "epoch": "e1"})


def test_every_kind_has_its_key():
    assert key_of(P, _posture("R2")) == "rhlf/t/robot/R2/posture"
    assert key_of(P, Message("status", "R2", 1, 1.0, {"robot": "R2", "state": "running"})) == "rhlf/t/robot/R2/status"
    assert key_of(P, Message("fix", "ceiling-1", 1, 1.0, fix_body("R3", 0.9, 1.0, 2.0, 0.1))) \
        == "rhlf/t/robot/R3/fix/ceiling-1"
    assert key_of(P, _command("R3")) == "rhlf/t/robot/R3/command/server"
    assert key_of(P, _command("*")) == "rhlf/t/team/command/server"
    assert key_of(P, _heartbeat("R2")) == "rhlf/t/robot/R2/heartbeat/server"
    assert key_of(P, _heartbeat(None)) == "rhlf/t/team/heartbeat/server"
    assert [kind_of_key(k) for k in ("robot/R2/posture", "robot/R2/fix/server", "team/formation/server")] \
        == ["posture", "fix", "formation"]


def test_a_neighbours_message_reaches_only_the_robot_it_is_addressed_to():
    from rhlf.runtime.messages import neighbours_body
    msg = Message("neighbours", "server", 1, 1.0, neighbours_body("R3", {}))
    assert key_of("rhlf/t", msg) == "rhlf/t/robot/R3/neighbours/server"
    assert any(matches(e, "robot/R3/neighbours/server") for e in agent_interest("R3", ["R2"]))
    assert not any(matches(e, "robot/R3/neighbours/server") for e in agent_interest("R4", ["R3"]))
    assert not any(matches(e, "robot/R1/posture") for e in agent_interest("R3", ["R2"]))    # no other postures


@pytest.mark.parametrize("expression, key, hit", [
    ("robot/R2/*/*", "robot/R2/fix/server", True),
    ("robot/R2/*/*", "robot/R2/posture", False),
    ("robot/R2/*/*", "robot/R20/fix/server", False),
    ("robot/*/*", "robot/R1/posture", True),
    ("robot/*/*", "robot/R1/fix/server", False),
    ("**", "team/formation/server", True),
    ("robot/**", "robot", True),
    ("team/*/server", "team/command/server", True),
])
def test_key_expressions_match_as_zenoh_does(expression, key, hit):
    assert matches(expression, key) is hit


def test_leaders_over_the_whole_schedule():
    robots = ("R1", "R2", "R3", "R4")
    column = Formation("column", robots, "R1", {"R2": Sbos("R2", "R1", 1.0, math.pi), "R3": Sbos("R3", "R2", 1.0, math.pi),
                                                 "R4": Sbos("R4", "R3", 1.0, math.pi)})
    wedge = Formation("wedge", robots, "R1", {"R2": Sbos("R2", "R1", 1.0, 2.5), "R3": Sbos("R3", "R1", 1.0, -2.5),
                                              "R4": Sbos("R4", "R3", 1.0, math.pi)})
    schedule = Schedule((ScheduleEntry(0.0, column), ScheduleEntry(30.0, wedge)))
    assert leaders_over(schedule, "R3") == ("R1", "R2")
    assert leaders_over(schedule, "R4") == ("R3",)
    assert leaders_over(schedule, "R1") == ()


def test_each_member_receives_only_its_keys():
    hub = InProcessHub()
    buses = {n: InProcessBus(hub, P) for n in ("server", "R1", "R2", "R3", "observer")}
    buses["server"].set_interest(server_interest())
    buses["R1"].set_interest(agent_interest("R1"))
    buses["R2"].set_interest(agent_interest("R2", ["R1"]))
    buses["R3"].set_interest(agent_interest("R3", ["R2"]))
    got: dict[str, list[tuple]] = {n: [] for n in buses}
    for n, b in buses.items():
        b.subscribe(None, lambda m, n=n: got[n].append((m.kind, m.sender, m.body.get("robot", m.body.get("target")))))
    for r in ("R1", "R2", "R3"):
        buses[r].publish(_posture(r))
        buses[r].publish(Message("clock", r, 2, 1.0, {"robot": r}))
        buses["server"].publish(Message("fix", "server", 3, 1.0, fix_body(r, 0.9, 1.0, 2.0, 0.1)))
        buses["server"].publish(_heartbeat(r))
    buses["server"].publish(_command("R1"))
    buses["server"].publish(_command("*"))
    buses["server"].publish(Message("team", "server", 9, 1.0, {"postures": {}, "lost": []}))
    assert sorted(got["R3"]) == sorted([("posture", "R2", "R2"), ("fix", "server", "R3"), ("heartbeat", "server", "R3"),
                                        ("command", "server", "*")])
    assert sorted(got["R2"]) == sorted([("posture", "R1", "R1"), ("fix", "server", "R2"), ("heartbeat", "server", "R2"),
                                        ("command", "server", "*")])
    assert sorted(got["R1"]) == sorted([("fix", "server", "R1"), ("heartbeat", "server", "R1"),
                                        ("command", "server", "R1"), ("command", "server", "*")])
    assert sorted(got["server"]) == sorted([(k, r, r) for r in ("R1", "R2", "R3") for k in ("posture", "clock")])
    assert len(got["observer"]) == 3 * 4 + 3, "an observer hears everything"
    assert buses["R3"].stats.received == 4 and buses["R3"].stats.rejected == 0


def test_a_new_schedule_moves_a_followers_subscriptions(tmp_path):
    switch = load_scenario("switch")
    robots = switch.schedule.robots
    column = Formation("column", robots, "R1", {"R2": Sbos("R2", "R1", 1.0, math.pi), "R3": Sbos("R3", "R2", 1.0, math.pi)})
    with EmulatedTeam(switch, TeamSettings(gains="constant")) as team:
        r3 = team.agents["R3"]
        assert {"robot/R1/posture", "robot/R2/posture"} <= set(r3._direct_bus.interest)
        heard = []
        r3.bus.subscribe("posture", lambda m: heard.append(m.sender))
        team.run(1.0)
        assert {"R1", "R2"} <= set(heard)
        team.server.schedule = Schedule.single(column)
        team.run(3.0)
        assert r3.core.schedule == team.server.schedule
        assert "robot/R1/posture" not in r3._direct_bus.interest
        heard.clear()
        team.run(4.0)
        assert set(heard) == {"R2"}, "R3 follows R2 alone now: R1's postures no longer reach it"
        assert r3.state == "running"
