"""An agent's telemetry on the team bus: the control row and the decoded SIP every cycle, and each camera fix with
the estimator's verdict; validated like every message, and heard by observers only (``rhlf view``)."""
from __future__ import annotations

import json
import logging
from types import SimpleNamespace

import pytest

from rhlf.formation.scenario import load_scenario
from rhlf.runtime.bus import InProcessBus, InProcessHub
from rhlf.runtime.config import lab_config_from_dict
from rhlf.runtime.bus_keys import agent_interest, key_of, server_interest
from rhlf.runtime.emulated import EmulatedTeam, TeamSettings
from rhlf.runtime.messages import (Codec, Message, MessageError, fix_body, telemetry_control, telemetry_fix,
                                   telemetry_sip)

P = "rhlf/t"


def _sip(t: float = 5.0):
    return SimpleNamespace(t=t, sip_count=7, pose=(1.2345678, -0.5, 0.25), v=0.3, w=-0.1, left_wheel=0.31,
                           right_wheel=0.29, battery=12.7, stalled=False, motors_enabled=True, estop=False,
                           sonar=(0.5, None, 4.999) + (None,) * 13)


def _row() -> dict:
    return {"t": 4.0, "x": 1.0, "y": 0.0, "theta": 0.1, "e_x": 0.0123456789, "e_y": -0.02, "e_theta": 0.003,
            "k_x": 0.8, "k_theta": 2.0, "k_y": 4.0, "x_d": 1.1, "y_d": 0.0, "theta_d": 0.0, "v_d": 0.3, "w_d": 0.0,
            "decision_time_s": 2e-4, "latency_s": float("nan"), "reason": "", "state": "running"}


def _telemetry(robot: str = "R2", seq: int = 1) -> Message:
    body = {"robot": robot, "control": telemetry_control("follower", "running", "", 0.3, -0.1, 0.31, -0.09, _row()),
            "sip": telemetry_sip(_sip())}
    return Message("telemetry", robot, seq, 5.0, body)


def test_a_cycles_telemetry_round_trips_with_the_recordings_field_names():
    m = _telemetry()
    back = Codec().decode(Codec().encode(m))
    assert back == m
    c, s = back.body["control"], back.body["sip"]
    assert c["e_x"] == 0.01235 and c["t_schedule"] == 4.0 and c["k_theta"] == 2.0 and c["v_cmd"] == 0.31
    assert "latency_s" not in c, "a non-finite number is left out, not sent"
    assert s["x"] == 1.23457 and s["battery"] == 12.7 and s["sonar"][:3] == [0.5, None, 4.999] and s["seq"] == 7
    assert telemetry_sip(SimpleNamespace(t=5.0, pose=None, v=0.0, w=0.0)) is None, "a lost SIP has no summary"


def test_a_fix_verdict_travels_alone():
    verdict = SimpleNamespace(value="rejected")
    body = {"robot": "R2", "fix": telemetry_fix(fix_body("R2", 4.9, 1.0, 2.0, None), "server", verdict)}
    back = Codec().decode(Codec().encode(Message("telemetry", "R2", 3, 5.0, body)))
    assert back.body["fix"] == {"t_image": 4.9, "x": 1.0, "y": 2.0, "camera": "", "sender": "server",
                                "outcome": "rejected"}


@pytest.mark.parametrize("mutate, reason", [
    (lambda b: b["control"].update(e_x="big"), "telemetry message: body.control.e_x: must be a number, got 'big'"),
    (lambda b: b["control"].pop("v_cmd"), "telemetry message: body.control.v_cmd: missing"),
    (lambda b: b["control"].update(state="dancing"), "telemetry message: body.control.state: must be one of"),
    (lambda b: b["sip"].update(stalled=1), "telemetry message: body.sip.stalled: must be true or false"),
    (lambda b: b["sip"].update(seq=-1), "telemetry message: body.sip.seq: must be an integer >= 0"),
    (lambda b: b["sip"]["sonar"].__setitem__(1, -0.2), "telemetry message: body.sip.sonar[1]: must be >= 0"),
    (lambda b: b["sip"].update(sonar=[0.1] * 40), "telemetry message: body.sip.sonar: must be a list of at most 32"),
    (lambda b: b.update(fix={"x": 1.0, "y": 2.0}), "telemetry message: body.fix.t_image: missing"),
    (lambda b: b.update(control=[1]), "telemetry message: body.control: must be an object"),
    (lambda b: [b.pop("control"), b.pop("sip")], "telemetry message: body: a telemetry message needs"),
])
def test_a_bad_field_drops_the_message_with_a_reason_naming_it(mutate, reason, caplog):
    doc = json.loads(Codec().encode(_telemetry()))
    mutate(doc["body"])
    data = json.dumps(doc).encode()
    with pytest.raises(MessageError) as err:
        Codec().decode(data)
    assert reason in str(err.value)
    hub = InProcessHub()
    sender, viewer = InProcessBus(hub, P), InProcessBus(hub, P)
    got = []
    viewer.subscribe(None, got.append)
    with caplog.at_level(logging.WARNING, logger="rhlf.runtime.bus"):
        sender.publish_raw("telemetry", "R2", data)
    assert got == [] and viewer.stats.rejected == 1 and reason in caplog.text


def test_telemetry_reaches_observers_only():
    """The per-robot subscriptions stay flat: no follower hears another robot's telemetry (nor its own), nor does
    the group server; an observer hears everyone's."""
    assert key_of(P, _telemetry("R2")) == "rhlf/t/robot/R2/telemetry"
    hub = InProcessHub()
    buses = {n: InProcessBus(hub, P) for n in ("server", "R1", "R2", "R3", "observer")}
    buses["server"].set_interest(server_interest(camera_fixes=True))
    buses["R1"].set_interest(agent_interest("R1"))
    buses["R2"].set_interest(agent_interest("R2", ["R1"]))
    buses["R3"].set_interest(agent_interest("R3", ["R1", "R2"]))
    got: dict[str, list[str]] = {n: [] for n in buses}
    for n, b in buses.items():
        b.subscribe(None, lambda m, n=n: got[n].append(m.sender))
    for seq, r in enumerate(("R1", "R2", "R3")):
        buses[r].publish(_telemetry(r, seq))
    assert got["server"] == [] and got["R1"] == [] and got["R2"] == [] and got["R3"] == []
    assert sorted(got["observer"]) == ["R1", "R2", "R3"]


def test_each_agent_publishes_one_telemetry_message_per_control_cycle():
    with EmulatedTeam(load_scenario("switch"), TeamSettings(gains="constant")) as team:
        observer = InProcessBus(team.hub)
        heard: dict[str, list[Message]] = {}
        observer.subscribe("telemetry", lambda m: heard.setdefault(m.sender, []).append(m))
        cycles = {n: a.cycles for n, a in team.agents.items()}
        team.run(3.0)
        for name, agent in team.agents.items():
            assert agent.drain_outbox(5.0)
            done = agent.cycles - cycles[name]
            controls = [m for m in heard[name] if "control" in m.body]
            assert done >= 25 and len(controls) == done, name
        follower = [m.body["control"] for m in heard["R2"] if "e_x" in m.body.get("control", {})]
        assert follower and all(c["role"] == "follower" and "k_x" in c for c in follower)
        assert all("sip" in m.body for m in heard["R2"] if "control" in m.body)
        verdicts = [m.body["fix"]["outcome"] for m in heard["R2"] if "fix" in m.body]
        assert verdicts and "applied" in verdicts, "the camera's fixes come with the estimator's verdict"


def test_team_telemetry_false_in_the_lab_config_keeps_it_off_the_bus():
    d = {"team": {"name": "t", "clock": "virtual", "telemetry": False}, "scenario": {"file": "switch"},
         "camera": {"source": "emulated"}, "bus": {"backend": "inprocess"},
         "robots": {"R1": {"port": "emu://R1"}, "R2": {"port": "emu://R2"}, "R3": {"port": "emu://R3"}}}
    assert lab_config_from_dict(d).telemetry is False
    assert lab_config_from_dict({**d, "team": {"name": "t", "clock": "virtual"}}).telemetry is True
    with EmulatedTeam(load_scenario("switch"), TeamSettings(gains="constant", telemetry=False)) as team:
        observer = InProcessBus(team.hub)
        kinds: list[str] = []
        observer.subscribe(None, lambda m: kinds.append(m.kind))
        team.run(1.0)
        assert "posture" in kinds and "telemetry" not in kinds
