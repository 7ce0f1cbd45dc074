"""Team-bus messages and the in-process bus: schema, validation, signatures, authorisation, delivery, faults."""
from __future__ import annotations

import json
import logging

import pytest

from rhlf.runtime.bus import InProcessBus, InProcessHub
from rhlf.runtime.messages import Codec, Message, MessageError, authorised, fix_body, posture_body


def _posture(seq=1, t=1.0, robot="R1", **kw):
    return Message("posture", robot, seq, t, posture_body(robot, t, 1.0, 2.0, 0.5, 0.15, 0.0, **kw))


def test_roundtrip_every_kind():
    c = Codec()
    msgs = [
        _posture(std=(0.01, 0.01, 0.02)),
        Message("status", "R2", 3, 2.0, {"robot": "R2", "state": "holding", "reason": "leader R1 stale",
                                         "schedule": [[0.0, "triangle", 0.0], [30.7, "column", 20.0]]}),
        Message("fix", "server", 4, 2.0, fix_body("R3", 1.5, 0.3, 0.2, None, 0.01)),
        Message("formation", "server", 5, 0.0, {"t0": 0.0, "schedule": {"robots": ["R1", "R2"], "group_leader": "R1",
                                                                       "formations": {}, "schedule": []}}),
        Message("command", "server", 6, 3.0, {"target": "*", "action": "teleop", "v": 0.1, "w": 0.0, "epoch": "e1"}),
        Message("team", "server", 7, 3.0, {"postures": {"R1": posture_body("R1", 3.0, 0, 0, 0, 0, 0)}, "lost": ["R3"]}),
        Message("heartbeat", "server", 8, 3.1, {"epoch": "e1", "state": "running", "echo": {"R2": [3.0, 3.05]},
                                                "config_hash": "ab", "code_version": "0.1.0+cd"}),
        Message("clock", "R2", 9, 3.2, {"robot": "R2"}),
        Message("preflight", "R2", 10, 3.3, {"robot": "R2", "machine": "pc2", "ok": False, "problems": ["battery"],
                                             "config_hash": "ab", "code_version": "x", "clock_offset_s": 0.001}),
        Message("command", "server", 11, 3.4, {"target": "*", "action": "resume", "epoch": "e1", "t0": 1.0}),
    ]
    for m in msgs:
        back = c.decode(c.encode(m))
        assert back == m


@pytest.mark.parametrize("mutate, reason", [
    (lambda d: d.update(v=2), "unknown message version 2"),
    (lambda d: d.update(v="1"), "unknown message version"),
    (lambda d: d.pop("v"), "unknown message version None"),
    (lambda d: d.update(kind="gossip"), "unknown message kind"),
    (lambda d: d.update(sender="R 1"), "posture message: sender: must be an id"),
    (lambda d: d.update(seq=-1), "posture message: seq: must be an integer >= 0, got -1"),
    (lambda d: d.update(seq=True), "posture message: seq: must be an integer >= 0, got True"),
    (lambda d: d.update(t="now"), "posture message: t: must be a number"),
    (lambda d: d["body"].pop("x"), "posture message: body.x: missing"),
    (lambda d: d["body"].update(theta=[1]), "posture message: body.theta: must be a number, got [1]"),
    (lambda d: d["body"].update(state="dancing"), "posture message: body.state: must be one of"),
    (lambda d: d["body"].update(std=[0.1, -1, 0.1]), "posture message: body.std[1]: must be >= 0"),
    (lambda d: d.update(body=[]), "posture message: body: must be an object"),
])
def test_malformed_documents_rejected_with_reason(mutate, reason):
    doc = json.loads(Codec().encode(_posture()))
    mutate(doc)
    with pytest.raises(MessageError) as err:
        Codec().decode(json.dumps(doc).encode())
    assert reason in str(err.value)


@pytest.mark.parametrize("data, reason", [
    (b"\xff\xfe", "not valid UTF-8 JSON"),
    (b"{not json", "not valid UTF-8 JSON"),
    (b"[1, 2]", "must be a JSON object"),
    (b'{"v": 1, "kind": "posture", "sender": "R1", "seq": 1, "t": NaN, "body": {}}', "non-finite"),
    (b"x" * (70 * 1024), "exceeds"),
])
def test_garbage_rejected(data, reason):
    with pytest.raises(MessageError) as err:
        Codec().decode(data)
    assert reason in str(err.value)


def test_signatures():
    signed, other, plain = Codec(b"team-secret"), Codec(b"wrong"), Codec()
    data = signed.encode(_posture())
    assert signed.decode(data).sender == "R1"
    with pytest.raises(MessageError, match="bad signature"):
        other.decode(data)
    with pytest.raises(MessageError, match="unsigned"):
        signed.decode(plain.encode(_posture()))
    doc = json.loads(data)
    doc["body"]["x"] = 9.0                     # tampered in transit
    with pytest.raises(MessageError, match="bad signature"):
        signed.decode(json.dumps(doc).encode())


def test_authorisation_rules():
    cmd = Message("command", "R2", 1, 0.0, {"target": "R1", "action": "stop"})
    assert "only the group server" in authorised(cmd, "server")
    assert authorised(Message("command", "server", 1, 0.0, {"target": "R1", "action": "stop"}), "server") is None
    spoof = Message("posture", "R2", 1, 0.0, posture_body("R1", 0, 0, 0, 0, 0, 0))
    assert "sent by 'R2'" in authorised(spoof, "server")
    assert authorised(_posture(), "server") is None


def test_outgoing_invalid_message_raises():
    with pytest.raises(MessageError):
        Codec().encode(Message("posture", "R1", 0, float("nan"), posture_body("R1", 0, 0, 0, 0, 0, 0)))


def test_in_process_delivery_order_kinds_and_isolation():
    hub = InProcessHub()
    a, b = InProcessBus(hub), InProcessBus(hub)
    other_team = InProcessBus(hub, prefix="rhlf/other")
    got, every, foreign = [], [], []
    b.subscribe("posture", got.append)
    b.subscribe(None, every.append)
    other_team.subscribe(None, foreign.append)
    for i in range(5):
        a.publish(_posture(seq=i, t=0.1 * i))
    a.publish(Message("status", "R1", 9, 1.0, {"robot": "R1", "state": "running", "reason": ""}))
    assert [m.seq for m in got] == [0, 1, 2, 3, 4]
    assert [m.kind for m in every] == ["posture"] * 5 + ["status"]
    assert foreign == []
    assert b.stats.received == 6 and a.stats.published == 6


def test_malformed_on_the_bus_is_logged_and_never_raises(caplog):
    hub = InProcessHub()
    a, b = InProcessBus(hub), InProcessBus(hub)
    got = []
    b.subscribe(None, got.append)
    with caplog.at_level(logging.WARNING, logger="rhlf.runtime.bus"):
        a.publish_raw("posture", "R1", b"{broken")
        a.publish_raw("posture", "R1", json.dumps({"v": 7, "kind": "posture"}).encode())
        a.publish_raw("posture", "R2", Codec().encode(_posture(robot="R1")))   # wrong key for its sender
    assert got == []
    assert b.stats.rejected == 3
    text = caplog.text
    assert "not valid UTF-8 JSON" in text and "unknown message version 7" in text and "arrived under key" in text
    a.publish(_posture())
    assert len(got) == 1                       # still working after the garbage


def test_rejections_differing_only_in_their_numbers_are_one_reason_logged_once(caplog):
    bus = InProcessBus(InProcessHub())
    with caplog.at_level(logging.WARNING, logger="rhlf.runtime.bus"):
        for skew in (-4.92, -4.83, -4.71):
            bus.reject("command/server", f"R2: its time stamp is {skew:+.2f} s from team time (window 1 s)")
    assert bus.stats.rejected == 3
    assert bus.stats.reasons == {"R2: its time stamp is # s from team time (window # s)": 3}
    assert caplog.text.count("rejected message") == 1 and "-4.92 s" in caplog.text   # the first, in full


def test_failing_handler_does_not_break_delivery():
    hub = InProcessHub()
    a, b = InProcessBus(hub), InProcessBus(hub)
    got = []

    def bad(msg):
        raise RuntimeError("boom")

    b.subscribe("posture", bad)
    b.subscribe("posture", got.append)
    a.publish(_posture())
    assert len(got) == 1 and b.stats.callback_errors == 1


def test_hub_drop_fault_and_close():
    hub = InProcessHub()
    a, b = InProcessBus(hub), InProcessBus(hub)
    got = []
    b.subscribe("posture", got.append)
    hub.drop = lambda key, data: key.endswith("/robot/R1/posture")
    a.publish(_posture(robot="R1"))
    a.publish(_posture(robot="R2"))
    assert [m.sender for m in got] == ["R2"] and hub.dropped == 1
    hub.drop = None
    b.close()
    a.publish(_posture(robot="R1"))
    assert len(got) == 1


def test_signed_team_rejects_outsider():
    hub = InProcessHub()
    team = Codec(b"k")
    member, receiver, outsider = InProcessBus(hub, codec=team), InProcessBus(hub, codec=team), InProcessBus(hub)
    got = []
    receiver.subscribe(None, got.append)
    outsider.publish(Message("command", "server", 1, 0.0, {"target": "*", "action": "stop", "epoch": "e1"}))
    member.publish(_posture())
    assert [m.kind for m in got] == ["posture"]
    assert receiver.stats.rejected == 1


def test_hub_decodes_once_per_team_key(monkeypatch):
    """Endpoints with the same key share one decode; one with another key still judges the message itself."""
    hub = InProcessHub()
    team = Codec(b"k")
    sender, same1, same2, other = (InProcessBus(hub, codec=team), InProcessBus(hub, codec=Codec(b"k")),
                                   InProcessBus(hub, codec=team), InProcessBus(hub, codec=Codec(b"other")))
    got = {name: [] for name in ("same1", "same2", "other")}
    same1.subscribe("posture", got["same1"].append)
    same2.subscribe("posture", got["same2"].append)
    other.subscribe("posture", got["other"].append)
    decodes = []
    real = Codec.decode
    monkeypatch.setattr(Codec, "decode", lambda self, data: decodes.append(self.key) or real(self, data))
    sender.publish(_posture())
    assert decodes.count(b"k") == 1 and decodes.count(b"other") == 1
    assert len(got["same1"]) == len(got["same2"]) == 1 and got["other"] == []
    assert other.stats.rejected == 1 and "bad signature" in next(iter(other.stats.reasons))
    assert sender.stats.received == same1.stats.received == 1


@pytest.mark.parametrize("schedule, reason", [
    ([[0.0, "triangle"]], "status message: body.schedule[0]: must be [t s, formation name, transition s]"),
    ([[0.0, "tri angle", 0.0]], "status message: body.schedule[0][1]: must be an id"),
    ([[0.0, "column", -1.0]], "status message: body.schedule[0][2]: must be >= 0"),
    ("column", "status message: body.schedule: must be a list"),
])
def test_a_status_with_a_malformed_schedule_is_refused(schedule, reason):
    msg = Message("status", "R2", 3, 2.0, {"robot": "R2", "state": "running", "reason": "", "schedule": schedule})
    with pytest.raises(MessageError) as err:
        Codec().decode(Codec().encode(msg))
    assert reason in str(err.value)


def test_a_neighbours_message_round_trips_and_a_malformed_one_is_refused():
    from rhlf.runtime.messages import neighbours_body
    body = neighbours_body("R3", {"R5": posture_body("R5", 12.34567, 1.23456, -0.5, 0.1, 0.2, 0.0)})
    assert body["near"] == [["R5", 12.346, 1.235, -0.5, 0.1, 0.2, 0.0]]           # mm, mrad, ms
    msg = Message("neighbours", "server", 4, 12.4, body)
    assert Codec().decode(Codec().encode(msg)) == msg
    for near, reason in (([["R5", 1.0, 2.0]], "body.near[0]: must be [robot, t_pose s"),
                         ([["R 5", 1.0, 0, 0, 0, 0, 0]], "body.near[0][0]: must be an id"),
                         ([["R5", 1.0, 0, "x", 0, 0, 0]], "body.near[0][3]: must be a number")):
        with pytest.raises(MessageError, match=reason.replace("[", r"\[").replace("]", r"\]")):
            Codec().decode(Codec().encode(Message("neighbours", "server", 5, 1.0, {"target": "R3", "near": near})))
    assert authorised(msg, "server") is None and "only the group server" in authorised(msg, "other")
