"""Team-bus messages: versioned, validated JSON documents with a sender id, a sequence number and timestamps.

Every message on the team bus is one UTF-8 JSON object::

    {"v": 1, "kind": "posture", "sender": "R1", "seq": 812, "t": 81.2, "body": {...}}

=========  ====================================================================================================
field      meaning
=========  ====================================================================================================
v          schema version, the integer :data:`VERSION` (1); any other value is rejected
kind       one of :data:`KINDS` (below)
sender     id of the publishing agent or group server, 1–64 characters ``[A-Za-z0-9_.-]``
seq        per-sender sequence number, integer ≥ 0 (lets a receiver drop duplicates and old messages)
t          publish time, s, on the team's time base (virtual time in the demo; synchronised wall time in a lab)
body       the kind's fields, all SI (m, s, rad, m/s, rad/s)
sig        optional: hex HMAC-SHA256 of the other fields when the team shares a key (:class:`Codec`)
=========  ====================================================================================================

Kinds and their bodies:

``posture`` (an agent, about its own robot)
    ``robot``, ``t_pose`` (s, time of the estimate), ``x``, ``y`` (m), ``theta`` (rad), ``v`` (m/s), ``w``
    (rad/s), optional ``std`` = [σx m, σy m, σθ rad], ``state`` (an :data:`AGENT_STATES` value), optional
    ``limits`` = [v_max m/s, ω_max rad/s, a_max m/s², α_max rad/s²], the robot's own (all > 0).
``status`` (an agent; on every change and again every second, so a restarted server learns the team's state)
    ``robot``, ``state``, ``reason`` (text), optional ``link`` (the client's link state as text), ``paused_at``
    (s of schedule time at which the robot's hold or stop paused the schedule), ``team_stop`` (true: the
    robot asks the server to stop the whole team, e.g. for a low battery), and from a follower ``schedule``:
    the entries of the schedule it runs, [[t s, formation name, transition s]] (a restarted server continues
    the team's switches to and from its column from them).
``clock`` (an agent, on every heartbeat it accepts: the first half of the clock exchange)
    ``robot``; the message's ``t`` is the agent's send time on its own clock.
``preflight`` (an agent, every second until the run starts and whenever its result changes)
    ``robot``, ``machine`` (host name), ``ok`` (true when every check passed), ``problems`` (list of texts,
    each naming the machine, the robot and the fix), ``config_hash``, ``code_version``, optional
    ``clock_offset_s``, ``clock_delay_s`` and ``clock_bound_s`` (s, measured: the offset, the round trip of the
    exchange it comes from, and the bound of its error), ``battery_v`` and ``low_battery_v`` (V).
``fix`` (the group server or a camera workstation named in the lab config: a camera fix for one robot)
    ``robot``, ``t_image`` (s), ``x``, ``y`` (m), optional ``theta`` (rad), ``std_m`` (m), ``std_rad`` (rad),
    ``cov`` (the 3 × 3 covariance of (x, y, θ), or 2 × 2 of (x, y) without theta; m², m·rad, rad²).
``formation`` (the group server: the schedule in force)
    ``t0`` (s, team time at which schedule time 0 falls), ``schedule``: the scenario TOML tables
    ``{"robots": [...], "group_leader": ..., "formations": {...}, "schedule": [...]}``.
``heartbeat`` (the group server, every ``heartbeat_period_s``, at least 5 Hz, to each robot)
    optional ``target`` (the robot it is addressed to; absent: the team), ``epoch`` (random id the server
    chose at its start), ``state`` (``waiting``, ``running`` or ``stopped``), ``echo`` ({robot: [t1, t2]}: the
    send time of that agent's latest ``clock`` message and its arrival time at the server, both s; the
    heartbeat's own ``t`` is the reply's send time), ``config_hash``, ``code_version``.
``command`` (the group server: leader and group commands)
    ``target`` (a robot id or ``"*"``), ``action`` (one of :data:`ACTIONS`), ``epoch`` (the server's), for
    ``teleop`` ``v`` (m/s) and ``w`` (rad/s), for ``start`` ``t0`` (s) and, while the team is paused,
    ``paused_at`` (s, the schedule time it paused at), for ``resume`` optional ``t0`` (s, the schedule's
    origin shifted by the hold).
``plan`` (an agent, about its own robot, every cycle once it drives: its cooperative plan, see
    :mod:`rhlf.formation.plan`)
    ``robot``, ``t0`` (s, team time of the first command), ``dt`` (s, > 0, each command's period), ``v`` and
    ``w`` (lists of 1–:data:`MAX_PLAN_STEPS` commands, m/s and rad/s, equally long), ``known`` (false: the
    robot's future is not known, e.g. a teleoperated leader, and ``v``/``w`` are its one current command).
``neighbours`` (the group server, each period, to each robot running the safety layer that has teammates
    within :data:`rhlf.runtime.guard.NEIGHBOUR_RADIUS_M` other than its leaders; once empty when the last left)
    ``target`` (the robot), ``near``: [[robot, t_pose s, x m, y m, theta rad, v m/s, w rad/s], ...] from the
    teammates' latest postures, rounded to :data:`NEIGHBOUR_DECIMALS` decimals.
``team`` (the group server: every robot's latest posture and who is lost)
    ``postures``: {robot: posture body}, ``lost``: [robot ids], ``formation``: name in force or null.
``telemetry`` (an agent, about its own robot, for observers only: no agent or server subscribes to it; once
    per control cycle, and at each camera fix the estimator judged)
    ``robot`` and one or more of: ``control`` (the cycle's run-log row: ``role``, ``state``, optional
    ``reason``, ``t_schedule`` (s), measured ``v``, ``w`` and sent ``v_cmd``, ``w_cmd`` (m/s, rad/s), and as
    far as known the tracking errors ``e_x``, ``e_y`` (m), ``e_theta`` (rad), gains ``k_x``, ``k_theta``,
    ``k_y``, desired ``x_d``, ``y_d`` (m), ``theta_d`` (rad), ``v_d`` (m/s), ``w_d`` (rad/s),
    ``decision_time_s`` and ``latency_s`` (s), the estimate ``x``, ``y``, ``theta``); ``sip`` (the decoded
    SIP: ``t_robot`` (s, robot clock), odometry ``x``, ``y`` (m), ``theta`` (rad), ``v``, ``w``, wheel speeds
    ``left_wheel``, ``right_wheel`` (m/s), ``battery`` (V), ``stalled``, ``motors_enabled``, ``estop``,
    ``sonar`` (ranges m, null where none)); ``fix`` (a camera fix and the estimator's verdict: ``t_image``
    (s), ``x``, ``y`` (m), optional ``theta`` (rad), ``camera``, ``sender``, ``outcome``). Numbers are sent
    with :data:`TELEMETRY_DECIMALS` decimals; the field names are those of the recording's ``/NAME/control``,
    ``/NAME/sip`` and ``/NAME/fix`` channels (:mod:`rhlf.recording.tap`).

Validation (:func:`decode`) never trusts a field: wrong types, non-finite numbers, missing fields, unknown kinds,
unknown versions and oversize documents raise :class:`MessageError` with the reason, naming the field's path
(``posture message: body.std[1]: must be >= 0, got -1``; the readers of :mod:`rhlf.schema.fields`). Fields not listed are
ignored, so version 1 can grow optional fields.
"""
from __future__ import annotations

import hashlib
import hmac
import json
from dataclasses import dataclass, field
from typing import Any, Mapping

from rhlf.schema import fields
from rhlf.schema.fields import FieldError, join

VERSION = 1
#: Largest encoded message accepted (bytes).
MAX_MESSAGE_BYTES = 64 * 1024
KINDS = ("posture", "status", "fix", "formation", "command", "team", "heartbeat", "clock", "preflight", "plan",
         "telemetry", "neighbours")
#: Kinds only the configured group server may send.
SERVER_KINDS = frozenset({"fix", "formation", "command", "team", "heartbeat", "neighbours"})
#: Kinds an agent sends about its own robot (the body's ``robot`` must be the sender).
ROBOT_KINDS = frozenset({"posture", "status", "clock", "preflight", "plan", "telemetry"})
#: Kinds only observers (``rhlf view``, recorders) subscribe to.
OBSERVER_KINDS = frozenset({"telemetry"})
#: Most commands in one ``plan`` message (10 s at 0.1 s).
MAX_PLAN_STEPS = 100
#: Decimals a plan's commands are sent with (0.1 mm/s, 0.1 mrad/s: below what the robot resolves).
PLAN_DECIMALS = 4
#: Decimals a neighbours message's numbers are sent with (1 mm, 1 mrad, 1 mm/s, 1 ms).
NEIGHBOUR_DECIMALS = 3
#: Most teammates in one neighbours message.
MAX_NEIGHBOURS = 256
#: Decimals a telemetry message's numbers are sent with (0.01 mm, 0.01 mrad, 10 µs).
TELEMETRY_DECIMALS = 5
#: The optional numbers of a telemetry message's ``control`` (a run-log row) and ``sip`` objects.
CONTROL_NUMBERS = ("t_schedule", "x", "y", "theta", "x_true", "y_true", "theta_true", "e_x", "e_y", "e_theta",
                   "k_x", "k_theta", "k_y", "x_d", "y_d", "theta_d", "v_d", "w_d", "decision_time_s", "latency_s")
SIP_NUMBERS = ("t_robot", "x", "y", "theta", "v", "w", "left_wheel", "right_wheel", "battery")
SIP_FLAGS = ("stalled", "motors_enabled", "estop")
#: Most sonar ranges in one telemetry message (a Pioneer has at most 32 sonars).
MAX_SONARS = 32
HEARTBEAT_STATES = ("waiting", "running", "stopped")
AGENT_STATES = ("starting", "waiting", "running", "holding", "stopped", "link_lost", "exited")
ACTIONS = ("start", "stop", "resume", "teleop", "shutdown")


class MessageError(ValueError):
    """A bus message that is malformed, of an unknown kind or version, or not authentic; the text says why."""


@dataclass(frozen=True)
class Message:
    """A decoded bus message (see the module docstring for the fields; ``t`` in s)."""

    kind: str
    sender: str
    seq: int
    t: float
    body: Mapping[str, Any] = field(default_factory=dict)
    v: int = VERSION


# ------------------------------------------------------------------------------------------ field checks
# Each check reads a body at path ``where`` (``body``) with the shared field readers; a FieldError names the
# field's path (``body.std[1]``) and becomes a MessageError in validate_document.

def _num(d: Mapping, key: str, where: str, required: bool = True) -> float | None:
    x = d.get(key)
    if x is None:
        if required:
            raise FieldError(join(where, key), "missing")
        return None
    return fields.number(x, join(where, key))


def _ident(d: Mapping, key: str, where: str) -> str:
    return fields.ident(d.get(key), join(where, key))


def _text(d: Mapping, key: str, where: str, limit: int = 500) -> str:
    return fields.string(d.get(key, ""), join(where, key), limit=limit, empty=True)


def _choice(d: Mapping, key: str, where: str, choices: tuple[str, ...]) -> str:
    return fields.choice(d.get(key), join(where, key), choices)


def _flag(d: Mapping, key: str, where: str) -> bool:
    return fields.boolean(d.get(key, False), join(where, key))


def _list(d: Mapping, key: str, where: str, limit: int) -> list:
    x = d.get(key, [])
    if not isinstance(x, list) or len(x) > limit:
        raise FieldError(join(where, key), f"must be a list of at most {limit} items")
    return x


def _object(d: Mapping, key: str, where: str) -> Mapping:
    return fields.table(d.get(key), join(where, key), "an object")


def _check_posture(b: Mapping, where: str) -> None:
    _ident(b, "robot", where)
    for k in ("t_pose", "x", "y", "theta", "v", "w"):
        _num(b, k, where)
    if b.get("std") is not None:
        fields.numbers(b["std"], join(where, "std"), 3, lo=0.0)
    _choice(b, "state", where, AGENT_STATES)
    if b.get("room") is not None:
        room = b["room"]
        if not isinstance(room, list) or len(room) != 2 or not isinstance(room[1], bool) \
                or (room[0] is not None and not _num({"w": room[0]}, "w", f"{where} room[0]") >= 0):
            raise MessageError(f"{where}: field 'room' must be [free width m >= 0 or null, blocked true/false]")
    if b.get("limits") is not None:
        fields.numbers(b["limits"], join(where, "limits"), 4, positive=True)


def _check_status(b: Mapping, where: str) -> None:
    _ident(b, "robot", where)
    _choice(b, "state", where, AGENT_STATES)
    _text(b, "reason", where)
    _text(b, "link", where, 64)
    _num(b, "paused_at", where, required=False)
    _flag(b, "team_stop", where)
    for i, e in enumerate(_list(b, "schedule", where, 256)):
        path = join(join(where, "schedule"), i)
        if not isinstance(e, list) or len(e) != 3:
            raise FieldError(path, "must be [t s, formation name, transition s]")
        fields.number(e[0], join(path, 0))
        fields.ident(e[1], join(path, 1))
        fields.number(e[2], join(path, 2), lo=0.0)


def _check_neighbours(b: Mapping, where: str) -> None:
    _ident(b, "target", where)
    for i, e in enumerate(_list(b, "near", where, MAX_NEIGHBOURS)):
        path = join(join(where, "near"), i)
        if not isinstance(e, list) or len(e) != 7:
            raise FieldError(path, "must be [robot, t_pose s, x m, y m, theta rad, v m/s, w rad/s]")
        fields.ident(e[0], join(path, 0))
        for k in range(1, 7):
            fields.number(e[k], join(path, k))


def _check_heartbeat(b: Mapping, where: str) -> None:
    if b.get("target") is not None:
        _ident(b, "target", where)
    _ident(b, "epoch", where)
    _choice(b, "state", where, HEARTBEAT_STATES)
    echo = b.get("echo", {})
    if not isinstance(echo, dict) or len(echo) > 256:
        raise FieldError(join(where, "echo"), "must be an object of at most 256 robots")
    for name, pair in echo.items():
        if not isinstance(pair, list) or len(pair) != 2:
            raise FieldError(join(where, f"echo[{name!r}]"), "must be [t1, t2]")
        fields.numbers(pair, join(where, f"echo[{name!r}]"), 2)
    _text(b, "config_hash", where, 128)
    _text(b, "code_version", where, 128)


def _check_clock(b: Mapping, where: str) -> None:
    _ident(b, "robot", where)


def _check_preflight(b: Mapping, where: str) -> None:
    _ident(b, "robot", where)
    _text(b, "machine", where, 255)
    fields.boolean(b.get("ok"), join(where, "ok"))
    problems = _list(b, "problems", where, 32)
    for i, p in enumerate(problems):
        fields.string(p, join(join(where, "problems"), i), limit=500, empty=True)
    _text(b, "config_hash", where, 128)
    _text(b, "code_version", where, 128)
    for k in ("clock_offset_s", "clock_delay_s", "clock_bound_s", "battery_v", "low_battery_v"):
        _num(b, k, where, required=False)


def _check_fix(b: Mapping, where: str) -> None:
    _ident(b, "robot", where)
    for k in ("t_image", "x", "y"):
        _num(b, k, where)
    _num(b, "theta", where, required=False)
    for k in ("std_m", "std_rad"):
        val = _num(b, k, where, required=False)
        if val is not None and not val > 0:
            raise FieldError(join(where, k), f"must be > 0, got {val!r}")
    cov = b.get("cov")
    if cov is not None:
        n = 2 if b.get("theta") is None else 3
        rows = fields.matrix(cov, join(where, "cov"), n)
        if any(not rows[i][i] > 0 for i in range(n)):
            raise FieldError(join(where, "cov"), "must have positive variances")


def _check_formation(b: Mapping, where: str) -> None:
    _num(b, "t0", where)
    s = _object(b, "schedule", where)
    # the structure is checked by rhlf.formation.graph when the receiver builds the schedule (FormationError)
    for k in ("robots", "formations", "schedule"):
        if k not in s:
            raise FieldError(join(join(where, "schedule"), k), "missing")


def _check_command(b: Mapping, where: str) -> None:
    if b.get("target") != "*":
        _ident(b, "target", where)
    action = _choice(b, "action", where, ACTIONS)
    _ident(b, "epoch", where)
    if action == "teleop":
        _num(b, "v", where)
        _num(b, "w", where)
    if action == "start":
        _num(b, "t0", where)
        _num(b, "paused_at", where, required=False)
    if action == "resume":
        _num(b, "t0", where, required=False)


def _check_team(b: Mapping, where: str) -> None:
    p = _object(b, "postures", where)
    for name, body in p.items():
        at = join(join(where, "postures"), name)
        _check_posture(fields.table(body, at, "an object"), at)
    lost = b.get("lost", [])
    if not isinstance(lost, list) or not all(isinstance(x, str) for x in lost):
        raise FieldError(join(where, "lost"), "must be a list of robot ids")


def _check_plan(b: Mapping, where: str) -> None:
    _ident(b, "robot", where)
    _num(b, "t0", where)
    dt = _num(b, "dt", where)
    if not dt > 0:
        raise FieldError(join(where, "dt"), f"must be > 0, got {dt!r}")
    n = None
    for k in ("v", "w"):
        seq = b.get(k)
        if not isinstance(seq, list) or not 1 <= len(seq) <= MAX_PLAN_STEPS:
            raise FieldError(join(where, k), f"must be a list of 1-{MAX_PLAN_STEPS} numbers")
        if n is not None and len(seq) != n:
            raise FieldError(join(where, k), f"'v' and 'w' differ in length ({n}, {len(seq)})")
        n = len(seq)
        for i, x in enumerate(seq):
            fields.number(x, join(join(where, k), i))
    if "known" in b:
        fields.boolean(b["known"], join(where, "known"))


def _check_telemetry(b: Mapping, where: str) -> None:
    _ident(b, "robot", where)
    parts = [k for k in ("control", "sip", "fix") if b.get(k) is not None]
    if not parts:
        raise FieldError(where, "a telemetry message needs 'control', 'sip' or 'fix'")
    if b.get("control") is not None:
        at = join(where, "control")
        c = _object(b, "control", where)
        _text(c, "role", at, 16)
        _choice(c, "state", at, AGENT_STATES)
        _text(c, "reason", at)
        for k in ("v", "w", "v_cmd", "w_cmd"):
            _num(c, k, at)
        for k in CONTROL_NUMBERS:
            _num(c, k, at, required=False)
    if b.get("sip") is not None:
        at = join(where, "sip")
        p = _object(b, "sip", where)
        if p.get("seq") is not None:
            fields.integer(p["seq"], join(at, "seq"), lo=0)
        for k in SIP_NUMBERS:
            _num(p, k, at, required=k not in ("left_wheel", "right_wheel", "battery"))
        for k in SIP_FLAGS:
            _flag(p, k, at)
        for i, r in enumerate(_list(p, "sonar", at, MAX_SONARS)):
            if r is not None:
                fields.number(r, join(join(at, "sonar"), i), lo=0.0)
    if b.get("fix") is not None:
        at = join(where, "fix")
        f = _object(b, "fix", where)
        for k in ("t_image", "x", "y"):
            _num(f, k, at)
        _num(f, "theta", at, required=False)
        _text(f, "camera", at, 64)
        _text(f, "sender", at, 64)
        _text(f, "outcome", at, 64)


_CHECKS = {"neighbours": _check_neighbours, "plan": _check_plan, "telemetry": _check_telemetry, "posture": _check_posture, "status": _check_status, "fix": _check_fix,
           "formation": _check_formation, "command": _check_command, "team": _check_team,
           "heartbeat": _check_heartbeat, "clock": _check_clock, "preflight": _check_preflight}


# ------------------------------------------------------------------------------------------ codec

class Codec:
    """Encodes and decodes bus messages; with a ``key`` it signs them and rejects unsigned or forged ones.

    The signature is HMAC-SHA256 over the canonical JSON (sorted keys, no spaces) of the document without
    ``sig``. A team key proves membership of the team; what a member may say is checked by the receiver
    (e.g. only the configured group server may send ``formation`` and ``command``; see
    :func:`authorised`).
    """

    def __init__(self, key: bytes | None = None) -> None:
        self.key = key

    def _sign(self, doc: Mapping) -> str:
        assert self.key is not None
        canonical = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()
        return hmac.new(self.key, canonical, hashlib.sha256).hexdigest()

    def encode(self, msg: Message) -> bytes:
        """The message as UTF-8 JSON bytes; validates first (raises :class:`MessageError`)."""
        doc = {"v": msg.v, "kind": msg.kind, "sender": msg.sender, "seq": msg.seq, "t": msg.t,
               "body": dict(msg.body)}
        validate_document(doc)
        if self.key is not None:
            doc["sig"] = self._sign(doc)
        data = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode("utf-8")
        if len(data) > MAX_MESSAGE_BYTES:
            raise MessageError(f"message of {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}")
        return data

    def decode(self, data: bytes | str) -> Message:
        """Parse and validate bytes from the bus; raises :class:`MessageError` with the reason."""
        if isinstance(data, str):
            data = data.encode("utf-8")
        if len(data) > MAX_MESSAGE_BYTES:
            raise MessageError(f"message of {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}")
        try:
            doc = json.loads(data.decode("utf-8"), parse_constant=_reject_constant)
        except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
            raise MessageError(f"not valid UTF-8 JSON: {exc}") from None
        if not isinstance(doc, dict):
            raise MessageError(f"a message must be a JSON object, got {type(doc).__name__}")
        sig = doc.pop("sig", None)
        validate_document(doc)
        if self.key is not None:
            if not isinstance(sig, str):
                raise MessageError(f"unsigned message from {doc['sender']!r} (the team requires signatures)")
            if not hmac.compare_digest(sig, self._sign(doc)):
                raise MessageError(f"bad signature on a {doc['kind']} message claiming to be from {doc['sender']!r}")
        return Message(doc["kind"], doc["sender"], int(doc["seq"]), float(doc["t"]), doc["body"], doc["v"])


def _reject_constant(name: str) -> float:
    raise MessageError(f"non-finite number {name} in message")


def validate_document(doc: Mapping) -> None:
    """Check a message document (a dict); raises :class:`MessageError` naming the first problem."""
    v = doc.get("v")
    if isinstance(v, bool) or v != VERSION:
        raise MessageError(f"unknown message version {v!r} (this agent speaks version {VERSION})")
    kind = doc.get("kind")
    if kind not in KINDS:
        raise MessageError(f"unknown message kind {kind!r} (known: {list(KINDS)})")
    try:
        _ident(doc, "sender", "")
        fields.integer(doc.get("seq"), "seq", lo=0)
        _num(doc, "t", "")
        _CHECKS[kind](_object(doc, "body", ""), "body")
    except FieldError as exc:
        raise MessageError(f"{kind} message: {exc}") from None


def authorised(msg: Message, server_id: str, cameras: frozenset[str] | tuple[str, ...] = ()) -> str | None:
    """Why ``msg`` must not be acted on (None if it may): server-only kinds from anyone but ``server_id`` (a
    ``fix`` may also come from one of the ``cameras``, the camera workstations' sender ids), and messages about
    a robot (posture, status, clock, preflight) whose sender is not that robot."""
    if msg.kind == "fix" and msg.sender in cameras:
        return None
    if msg.kind in SERVER_KINDS and msg.sender != server_id:
        return f"{msg.kind} message from {msg.sender!r}, but only the group server {server_id!r} may send it"
    if msg.kind in ROBOT_KINDS and msg.body.get("robot") != msg.sender:
        return f"{msg.kind} message about {msg.body.get('robot')!r} sent by {msg.sender!r}"
    return None


# ------------------------------------------------------------------------------------------ body builders

def neighbours_body(target: str, postures: Mapping[str, Mapping]) -> dict:
    """Body of a ``neighbours`` message to ``target`` from teammates' posture bodies (robot -> body)."""
    d = NEIGHBOUR_DECIMALS
    return {"target": target, "near": [[r, round(float(b["t_pose"]), d), *(round(float(b[k]), d) for k in
                                                                           ("x", "y", "theta", "v", "w"))]
                                       for r, b in postures.items()]}


def posture_body(robot: str, t_pose: float, x: float, y: float, theta: float, v: float, w: float,
                 state: str = "running", std: tuple[float, float, float] | None = None,
                 limits: list[float] | None = None) -> dict:
    """Body of a ``posture`` message (s, m, rad, m/s, rad/s; ``limits`` as
    :func:`rhlf.runtime.limits.limits_body` gives them)."""
    b = {"robot": robot, "t_pose": float(t_pose), "x": float(x), "y": float(y), "theta": float(theta),
         "v": float(v), "w": float(w), "state": state}
    if std is not None:
        b["std"] = [float(s) for s in std]
    if limits is not None:
        b["limits"] = limits
    return b


def fix_args(b: Mapping[str, Any], std_m: float, std_rad: float) -> tuple[float, float, float, float | None, list]:
    """(t_image s, x m, y m, θ rad or None, covariance rows) of a validated ``fix`` body, the covariance from its
    ``cov``, else from its ``std_m``/``std_rad``, else from the given defaults (m, rad)."""
    sm, sr = b.get("std_m", std_m), b.get("std_rad", std_rad)
    theta = b.get("theta")
    cov = b.get("cov") or ([[sm ** 2, 0, 0], [0, sm ** 2, 0], [0, 0, sr ** 2]] if theta is not None
                           else [[sm ** 2, 0], [0, sm ** 2]])
    return b["t_image"], b["x"], b["y"], theta, cov


def fix_body(robot: str, t_image: float, x: float, y: float, theta: float | None, std_m: float | None = None,
             std_rad: float | None = None, cov: Any = None) -> dict:
    """Body of a ``fix`` message (s, m, rad; ``cov`` the covariance rows, m², m·rad, rad²)."""
    b: dict[str, Any] = {"robot": robot, "t_image": float(t_image), "x": float(x), "y": float(y)}
    if theta is not None:
        b["theta"] = float(theta)
    if std_m is not None:
        b["std_m"] = float(std_m)
    if std_rad is not None:
        b["std_rad"] = float(std_rad)
    if cov is not None:
        b["cov"] = [[float(v) for v in row] for row in cov]
    return b


def plan_body(robot: str, t0: float, dt: float, v, w, known: bool = True) -> dict:
    """Body of a ``plan`` message: commands v (m/s), w (rad/s) per period dt (s) from team time t0 (s), rounded
    to :data:`PLAN_DECIMALS`."""
    return {"robot": robot, "t0": float(t0), "dt": float(dt), "v": [round(float(x), PLAN_DECIMALS) for x in v],
            "w": [round(float(x), PLAN_DECIMALS) for x in w], "known": bool(known)}


def _number(x, digits: int | None = None) -> float | None:
    """``x`` as a float (rounded to ``digits`` decimals if given); None for None, a flag and non-finite values."""
    if x is None or isinstance(x, bool):
        return None
    x = float(x)
    if x != x or abs(x) == float("inf"):
        return None
    return x if digits is None else round(x, digits)


def _r(x) -> float | None:
    """``x`` rounded to :data:`TELEMETRY_DECIMALS`, None for None and non-finite values."""
    return _number(x, TELEMETRY_DECIMALS)


def _without_none(d: dict) -> dict:
    return {k: v for k, v in d.items() if v is not None}


def control_fields(role: str, state: str, reason: str, v: float, w: float, v_cmd: float, w_cmd: float,
                   row: Mapping[str, Any] | None, digits: int | None = None) -> dict:
    """A control cycle's fields, as the recording's ``/NAME/control`` and a telemetry message's ``control`` carry
    them: measured (v m/s, w rad/s), the sent command (m/s, rad/s) and the run-log ``row``'s numbers (its ``t`` is
    ``t_schedule``; every one of :data:`CONTROL_NUMBERS`, None where missing or not finite, and all None before
    the start, without a row); numbers rounded to ``digits`` decimals if given."""
    c: dict[str, Any] = {"role": role, "state": state, "reason": reason[:500], "v": _number(v, digits) or 0.0,
                         "w": _number(w, digits) or 0.0, "v_cmd": _number(v_cmd, digits) or 0.0,
                         "w_cmd": _number(w_cmd, digits) or 0.0}
    row = row or {}
    c["t_schedule"] = _number(row.get("t"), digits)
    c.update((k, _number(row.get(k), digits)) for k in CONTROL_NUMBERS if k != "t_schedule")
    return c


def sip_fields(sip, digits: int | None = None) -> dict | None:
    """A decoded SIP's fields, as the recording's ``/NAME/sip`` and a telemetry message's ``sip`` carry them:
    its number (``seq``, the client's count of SIPs: SIPs read from the link together share their time, not their
    number), its time on the robot's link clock (``t_robot``, s), odometry pose (m, rad), v (m/s), w (rad/s), wheel
    speeds (m/s), battery (V), flags and sonar ranges (m, None where unknown); None for a lost SIP (no pose)."""
    if getattr(sip, "pose", None) is None:
        return None
    x, y, th = sip.pose
    seq = getattr(sip, "sip_count", None)
    p: dict[str, Any] = {"seq": None if seq is None else int(seq), "t_robot": _number(sip.t, digits),
                         "x": _number(x, digits), "y": _number(y, digits), "theta": _number(th, digits),
                         "v": _number(sip.v, digits), "w": _number(sip.w, digits)}
    p.update((k, _number(getattr(sip, k, None), digits)) for k in ("left_wheel", "right_wheel", "battery"))
    p.update((k, bool(getattr(sip, k, False))) for k in SIP_FLAGS)
    p["sonar"] = [_number(r, digits) for r in list(getattr(sip, "sonar", ()) or ())[:MAX_SONARS]]
    return p


def telemetry_control(role: str, state: str, reason: str, v: float, w: float, v_cmd: float, w_cmd: float,
                      row: Mapping[str, Any] | None) -> dict:
    """A telemetry message's ``control`` object: :func:`control_fields` rounded to :data:`TELEMETRY_DECIMALS`,
    without the numbers that are None and without an empty reason."""
    c = _without_none(control_fields(role, state, reason, v, w, v_cmd, w_cmd, row, TELEMETRY_DECIMALS))
    if not c["reason"]:
        del c["reason"]
    return c


def telemetry_sip(sip) -> dict | None:
    """A telemetry message's ``sip`` object: :func:`sip_fields` rounded to :data:`TELEMETRY_DECIMALS`, without
    the numbers that are None (the sonar list keeps its unknown ranges); None for a lost SIP."""
    p = sip_fields(sip, TELEMETRY_DECIMALS)
    return None if p is None else _without_none(p)


def telemetry_fix(body: Mapping[str, Any], sender: str, outcome: Any) -> dict:
    """A telemetry message's ``fix`` object: a ``fix`` body, who sent it and the estimator's verdict."""
    f = {"t_image": _r(body.get("t_image")), "x": _r(body.get("x")), "y": _r(body.get("y")),
         "theta": _r(body.get("theta")), "camera": str(body.get("camera", "") or "")[:64], "sender": sender,
         "outcome": str(getattr(outcome, "value", outcome))[:64]}
    return _without_none(f)
