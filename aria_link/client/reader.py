"""The reader thread: parses every byte of a session and turns its packets into the robot's state."""
from __future__ import annotations

import threading

from ..link import Link, LinkError
from ..protocol import (
    CONFIG_TYPE, RESET_TYPES, ConfigRecord, EncoderRecord, IoRecord, MalformedPacket, MotorSip, Packet,
    PacketParser, decode,
)
from .commands import Limits
from .core import RobotCore, log
from .state import LinkState, sip_ages


class ReaderMixin(RobotCore):
    """The reader thread of each session, and the handling of every packet the session receives."""

    def _start_reader(self, link: Link, parser: PacketParser, session: int) -> None:
        reader = threading.Thread(target=self._reader_main, args=(link, parser, session),
                                  name=f"aria-reader {self.name}", daemon=True)
        self._reader = reader
        reader.start()

    # ------------------------------------------------------------------ reader thread
    def _reader_main(self, link: Link, parser: PacketParser, session: int) -> None:
        self._counters.add("bytes_handled", parser.stats.bytes_in)  # what the handshake read, handled there
        try:
            while not self._closing and session == self._session:
                try:
                    t, data = link.read()
                except LinkError as exc:
                    if not self._closing:
                        self._lost(f"port failed: {exc}", session)
                    return
                if data:
                    # a chunk read is processed whole, even if the link was declared lost meanwhile:
                    # the capture has it before the untrack marker, so a replay takes it in too
                    packets = parser.feed(data, now=t)
                    ages = sip_ages(packets, self.sip_cycle_s, t, self._last_stamp())
                    for packet, age in zip(packets, ages):
                        self._on_packet(packet, t, session, link, age)
                    self._counters.add("bytes_handled", len(data))
        finally:
            self._end_session(session, parser)

    def _last_stamp(self) -> float | None:
        """The time stamp (s) of the last SIP this client took (None before the first)."""
        tracker = self._tracker
        return tracker.state.t if tracker is not None and tracker.state is not None else None

    @property
    def sip_cycle_s(self) -> float:
        """The robot's SIP period (s): its CONFIG's, else its profile's."""
        config = self.config.sip_cycle_s if self.config is not None else 0.0
        return config or self.profile.sip_cycle_s

    def _on_packet(self, packet: Packet, t: float, session: int, link: Link, age_s: float = 0.0) -> None:
        """Every packet of a session (handshake and reader), read from ``link`` at ``t`` (s of the clock);
        only tracked ones update the state. ``age_s``: how long before ``t`` the packet is taken to have
        arrived (s; see :func:`~aria_link.client.state.sip_ages`)."""
        if session != self._tracking_session:
            return
        kind = packet.type
        try:
            record = decode(packet, self.profile)
        except MalformedPacket as exc:
            self._counters.add("malformed")
            log.debug("%s: malformed packet 0x%02X: %s", self.name, kind, exc)
            return
        if isinstance(record, MotorSip):
            t, mono = t - age_s, link.last_read_monotonic - age_s
            with self._cond:
                state = self._tracker.update_sip(record, t, mono)
                self._state = state
                self._sip_seq += 1
                self._last_sip_t = t if self._timer is self.clock else mono
                self._cond.notify_all()
            if self._link_state is LinkState.STALE:
                with self._lock:
                    if self._link_state is LinkState.STALE and session == self._session:
                        self._set_link_state(LinkState.CONNECTED, "SIPs arriving again")
            self._sip_listeners.call(state)
        elif isinstance(record, IoRecord):
            with self._cond:
                self._tracker.update_io(record)
        elif isinstance(record, EncoderRecord):
            with self._cond:
                self._tracker.update_encoder(record)
        elif kind == CONFIG_TYPE:
            self._config_arrived(record)
        elif kind in RESET_TYPES:
            self._lost(f"robot reports a microcontroller reset (packet 0x{kind:02X})", session)

    def _config_arrived(self, record: ConfigRecord) -> None:
        """A CONFIG packet after the handshake (the one asked for then was lost): take its limits."""
        first = self.config is None
        self.config = record
        if not first or self._encoder is None:
            return
        with self._lock:
            self._encoder.limits = Limits.from_robot(self.profile, record)
            if self._limit_requests:
                self._write(self._encoder.limit_frames(**self._limit_requests))
        log.info("%s: CONFIG arrived late; limits now v %.3f m/s, w %.3f rad/s", self.name,
                 self._encoder.limits.v_max, self._encoder.limits.w_max)
