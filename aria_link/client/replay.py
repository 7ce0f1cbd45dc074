"""Offline replay of a capture: the received bytes go through the parser and the state tracker again.

The live client stamps each received chunk once and uses that time both for the capture and for the
state, starts a fresh parser on every link it opens, resets it when it says so (``mark parser-reset``),
and tracks SIPs between its ``mark track PROFILE`` and ``mark untrack`` markers. Replaying the same
rules over the capture therefore gives back the same sequence of :class:`RobotState` snapshots, which
makes a capture from a real robot a complete bug report.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

from ..link import CaptureRecord, iter_capture
from ..profiles import RobotProfile, load_profile
from ..protocol import (
    CONFIG_TYPE, ConfigRecord, EncoderRecord, IoRecord, MalformedPacket, MotorSip, PacketParser, ParserStats,
    decode, decode_config,
)
from .state import RobotState, StateTracker, sip_ages

log = logging.getLogger(__name__)


@dataclass
class ReplayResult:
    """What a replay found: the states, the last CONFIG, the commands sent, and parser counts."""

    states: list[RobotState] = field(default_factory=list)
    config: ConfigRecord | None = None
    profile: RobotProfile | None = None
    tx_bytes: int = 0
    rx_bytes: int = 0
    links: int = 0  #: links opened (1 + reconnects)
    parser: ParserStats = field(default_factory=ParserStats)


def _add(total: ParserStats, s: ParserStats) -> None:
    for name in total.__dict__:
        setattr(total, name, getattr(total, name) + getattr(s, name))


def _config_cycle(payload: bytes) -> float:
    """A CONFIG packet's SIP period (s; 0 when it says none or does not decode)."""
    try:
        return decode_config(payload).sip_cycle_s
    except MalformedPacket:
        return 0.0


def replay_records(records: Iterable[CaptureRecord], profile: RobotProfile | str | Path | None = None,
                   stats: ParserStats | None = None) -> Iterator[RobotState | ConfigRecord]:
    """Yield each RobotState (and each CONFIG record) the live client made from these records.

    ``profile`` overrides the one named by the capture's ``track`` marker (needed when the live
    client was given a profile object that has no name a built-in or file knows). Parser counts are
    added to ``stats`` if given.
    """
    forced = load_profile(profile) if isinstance(profile, (str, Path)) else profile
    tracker: StateTracker | None = None
    parser = PacketParser()
    tracking = False
    current: RobotProfile | None = forced
    cycle_s = 0.0   # the last CONFIG's SIP period (s), handshake included, as the live client keeps it
    for rec in records:
        kind = rec.kind
        if kind == "rx":
            packets = parser.feed(rec.data, now=rec.t)
            last_t = tracker.state.t if tracker is not None and tracker.state is not None else None
            ages = sip_ages(packets, cycle_s or (current.sip_cycle_s if current is not None else 0.0), rec.t, last_t)
            for packet, age in zip(packets, ages):
                if packet.type == CONFIG_TYPE:
                    cycle_s = _config_cycle(packet.payload) or cycle_s
                if not tracking or tracker is None:
                    continue
                try:
                    record = decode(packet, current)
                except MalformedPacket:
                    continue
                if isinstance(record, MotorSip):
                    yield tracker.update_sip(record, rec.t - age)
                elif isinstance(record, IoRecord):
                    tracker.update_io(record)
                elif isinstance(record, EncoderRecord):
                    tracker.update_encoder(record)
                elif packet.type == CONFIG_TYPE:
                    yield record
        elif kind == "open":
            if stats is not None:
                _add(stats, parser.stats)
            parser = PacketParser()
        elif kind == "mark":
            words = rec.info.split()
            if not words:
                continue
            if words[0] == "track":
                if current is None:
                    if len(words) < 2:
                        raise ValueError("capture's track marker names no profile; pass one")
                    current = load_profile(words[1])
                if tracker is None:
                    tracker = StateTracker(current)
                tracking = True
            elif words[0] == "untrack":
                tracking = False
            elif words[0] == "parser-reset":
                parser.reset()
    if stats is not None:
        _add(stats, parser.stats)


def replay_capture(path: str | Path, profile: RobotProfile | str | Path | None = None) -> ReplayResult:
    """Replay a capture file (see :func:`replay_records`) and collect the result."""
    result = ReplayResult()
    records = list(iter_capture(path))
    for rec in records:
        if rec.kind == "tx":
            result.tx_bytes += len(rec.data)
        elif rec.kind == "rx":
            result.rx_bytes += len(rec.data)
        elif rec.kind == "open":
            result.links += 1
    for item in replay_records(records, profile, result.parser):
        if isinstance(item, RobotState):
            result.states.append(item)
            result.profile = result.profile or (item.sip.profile if item.sip is not None else None)
        else:
            result.config = item
    return result
