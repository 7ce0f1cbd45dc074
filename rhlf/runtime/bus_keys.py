"""The team bus's key space: where each message goes, and what each member subscribes to.

A follower needs its leaders' postures, statuses and plans, the messages addressed to it (with the safety
layer, the server's ``neighbours``: the teammates its sonar can reach) and the server's team-wide messages,
nothing else; so messages are keyed by the robot they are about or addressed to, and
each member subscribes to just those keys (the Zenoh router then forwards nothing else to it, and an
agent's cost does not grow with the team). Keys, under the team's prefix (``rhlf/<team name>``):

=====================================  ==================================================================
``robot/<name>/<kind>``                what robot ``name``'s agent says about itself: ``posture``,
                                       ``status``, ``plan``, ``clock``, ``preflight``; and
                                       ``telemetry``, which only observers hear
``robot/<name>/<kind>/<sender>``       what ``sender`` addresses to robot ``name``: ``fix`` (the server or
                                       a camera workstation), ``command``, ``heartbeat``, ``neighbours``
                                       (the server)
``team/<kind>/<sender>``               team-wide: ``formation``, ``team``, a ``command`` to ``*``, a
                                       ``heartbeat`` without a target
=====================================  ==================================================================

Subscriptions are key expressions relative to the prefix (Zenoh's syntax: ``*`` one chunk, ``**`` any
number): :func:`agent_interest` for an agent (its leaders over the whole schedule, so a formation switch
needs no new subscription; a new schedule from the server resubscribes), :func:`server_interest` for the
group server, :data:`EVERYTHING` for observers (recorders, tests).
"""
from __future__ import annotations

from typing import Iterable, Mapping

from rhlf.formation.graph import Schedule

from .messages import OBSERVER_KINDS, ROBOT_KINDS, Message

#: Every key of the team (an observer's interest).
EVERYTHING = ("**",)
#: What a follower hears of each of its leaders.
LEADER_KINDS = ("posture", "status", "plan")
#: Kinds addressed to one robot (keyed ``robot/<name>/<kind>/<sender>``) when they name it.
ADDRESSED_KINDS = frozenset({"fix", "command", "heartbeat", "neighbours"})


def _addressee(kind: str, body: Mapping) -> str | None:
    if kind == "fix":
        return body.get("robot")
    target = body.get("target")
    return target if kind in ("command", "heartbeat", "neighbours") and target not in (None, "*") else None


def key_of(prefix: str, msg: Message) -> str:
    """The key ``msg`` is published under (see the module docstring)."""
    return message_key(prefix, msg.kind, msg.sender, _addressee(msg.kind, msg.body))


def message_key(prefix: str, kind: str, sender: str, to: str | None = None) -> str:
    """The key of a ``kind`` message from ``sender``, addressed ``to`` one robot (None: the team)."""
    if kind in ROBOT_KINDS:
        return f"{prefix}/robot/{sender}/{kind}"
    if to is not None:
        return f"{prefix}/robot/{to}/{kind}/{sender}"
    return f"{prefix}/team/{kind}/{sender}"


def kind_of_key(key: str) -> str:
    """The message kind of a prefix-relative key (``robot/R2/fix/server`` -> ``fix``)."""
    chunks = key.split("/")
    return chunks[2] if chunks[0] == "robot" and len(chunks) > 2 else chunks[1] if len(chunks) > 1 else ""


def leaders_over(schedule: Schedule, robot: str) -> tuple[str, ...]:
    """Every leader ``robot`` follows anywhere in ``schedule`` (in the schedule's robot order)."""
    found = {leader for e in schedule.entries if robot in e.formation.relations
             for leader in e.formation.relations[robot].leaders}
    return tuple(r for r in schedule.robots if r in found)


def agent_interest(robot: str, leaders: Iterable[str] = ()) -> tuple[str, ...]:
    """An agent's key expressions: what is addressed to it, the server's team-wide messages (not the ``team``
    snapshot) and its ``leaders``' :data:`LEADER_KINDS`."""
    keys = [f"robot/{robot}/*/*", "team/heartbeat/*", "team/formation/*", "team/command/*"]
    keys += [f"robot/{leader}/{kind}" for leader in leaders for kind in LEADER_KINDS]
    return tuple(keys)


def server_interest(camera_fixes: bool = False) -> tuple[str, ...]:
    """The group server's key expressions: what every agent says about its robot (but its ``telemetry``), and with ``camera_fixes``
    the camera workstations' fixes (the preflight's check that each marker is seen)."""
    own = tuple(f"robot/*/{kind}" for kind in sorted(ROBOT_KINDS - OBSERVER_KINDS))
    return own + (("robot/*/fix/*",) if camera_fixes else ())


def matches(expression: str, key: str) -> bool:
    """True when the (prefix-relative) key expression matches ``key``: ``*`` is one chunk, ``**`` any number
    of chunks (none included), any other chunk itself."""
    return _match(expression.split("/"), key.split("/"))


def _match(pattern: list[str], chunks: list[str]) -> bool:
    if not pattern:
        return not chunks
    head, rest = pattern[0], pattern[1:]
    if head == "**":
        return any(_match(rest, chunks[i:]) for i in range(len(chunks) + 1))
    return bool(chunks) and head in ("*", chunks[0]) and _match(rest, chunks[1:])


__all__ = ["ADDRESSED_KINDS", "EVERYTHING", "LEADER_KINDS", "agent_interest", "key_of", "kind_of_key", "leaders_over", "matches",
           "message_key", "server_interest"]
