"""The robot client: one connection to one robot, with a reader thread, a keeper thread and SI commands.

::

    with Robot.connect("/dev/ttyUSB0") as robot:       # or socket://127.0.0.1:8101, emu://r1, ...
        robot.enable_motors()
        robot.set_velocity(0.2, 0.1)                  # m/s, rad/s; repeat at least every 0.6 s
        state = robot.wait_for_sip(1.0)               # RobotState, SI units

Threads: the **reader** parses every byte, keeps the latest :class:`RobotState`, wakes
:meth:`Robot.wait_for_sip` and calls the SIP listeners; the **keeper** re-sends the motion commands
and the heartbeat (PULSE) well inside the firmware watchdog, applies the command timeout (zero
velocity when the application stops commanding), detects link loss (no SIP for ``link_timeout``, or
the port failing) and reconnects with backoff. After a reconnect nothing moves until the application
commands it again (and, since the robot was CLOSEd, re-enables the motors). Background threads never
raise into the application: they report through :attr:`Robot.link_state` and the link listeners.

All times are seconds of the ``clock`` given (:class:`~aria_link.clock.RealClock` by default; a
:class:`~aria_link.clock.VirtualClock` runs the client in lockstep with an emulator).
"""
from __future__ import annotations

import logging
import math
import threading
import time
from pathlib import Path

from ..clock import Clock, RealClock
from ..link import SERIAL_RATES, CaptureWriter, Link, LinkError, open_link
from ..profiles import ProfileError, RobotProfile, load_profile, profile_for_subtype
from ..protocol import (
    CONFIG_TYPE, RESET_TYPES, Command, ConfigRecord, EncoderRecord, IoRecord, MalformedPacket, MotorSip,
    Packet, PacketParser, decode, encode_command,
)
from . import safety
from .commands import CommandEncoder, Limits
from .errors import ConnectError, RobotClosed, SipTimeout
from .handshake import (
    HandshakeOptions, Identity, PacketChannel, autodetect_baud, open_robot, switch_baud, synchronise,
)
from .listeners import LinkEvents, LinkListener, SipListener, SipListeners
from .motion import RVEL0, VEL0, Channel, MotionSetpoint
from .reconnect import Backoff, stop_burst
from .state import LinkState, RobotState, StateTracker
from .stats import ClientStats, Counters

log = logging.getLogger(__name__)

_PULSE = encode_command(Command.PULSE)
_UP = (LinkState.CONNECTED, LinkState.STALE)
_CONFIG_REQUEST = encode_command(Command.CONFIG, 1)
_CONFIG_RETRIES = 10  #: CONFIG requests after the handshake, one a second, while none has arrived


def _positive(name: str, value: float, unit: str = "s") -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive number of {unit}, got {value!r}")
    return float(value)


class Robot:
    """A connected robot. Make one with :meth:`Robot.connect`; use it as a context manager.

    Thread-safe: commands may come from any thread. See the module docstring for the threads.
    """

    # ------------------------------------------------------------------ construction
    def __init__(self, url: str, *, baud: int = 9600, profile: str | Path | RobotProfile | None = None,
                 clock: Clock | None = None, command_timeout: float | None = 0.6, autobaud: bool = False,
                 switch_baud: bool = True, params_dir: str | Path | None = None,
                 capture: str | Path | CaptureWriter | None = None, reconnect: bool = True,
                 link_timeout: float = 2.0, stale_timeout: float = 0.5, heartbeat: float = 0.5,
                 refresh: float = 0.5,
                 backoff: tuple[float, float] = (0.2, 5.0), max_reconnect_attempts: int | None = None,
                 handshake: HandshakeOptions | None = None, read_timeout: float = 0.02,
                 handle_signals: bool = True, name: str | None = None) -> None:
        if not isinstance(url, str) or not url.strip():
            raise ValueError(f"url must be a port path or URL string, got {url!r}")
        if baud not in SERIAL_RATES:
            raise ValueError(f"baud must be one of {SERIAL_RATES}, got {baud!r}")
        if command_timeout is not None:
            _positive("command_timeout", command_timeout)
        _positive("link_timeout", link_timeout)
        _positive("stale_timeout", stale_timeout)
        _positive("heartbeat", heartbeat)
        _positive("refresh", refresh)
        if (not isinstance(backoff, tuple) or len(backoff) != 2 or not all(
                isinstance(b, (int, float)) and b > 0 for b in backoff) or backoff[0] > backoff[1]):
            raise ValueError(f"backoff must be (first, longest) positive seconds, got {backoff!r}")
        if max_reconnect_attempts is not None and (not isinstance(max_reconnect_attempts, int)
                                                   or max_reconnect_attempts < 0):
            raise ValueError(f"max_reconnect_attempts must be None or >= 0, got {max_reconnect_attempts!r}")
        self.url = url.strip()
        self.name = name or self.url
        self.clock: Clock = clock if clock is not None else RealClock()
        self._requested_baud = baud
        self._base_baud = baud
        self._profile_arg = profile
        self._params_dir = params_dir
        self._autobaud = bool(autobaud)
        self._switch_baud = bool(switch_baud)
        self._reconnect = bool(reconnect)
        self.link_timeout = float(link_timeout)
        self.stale_timeout = min(float(stale_timeout), self.link_timeout)
        self.heartbeat = float(heartbeat)
        self._backoff = (float(backoff[0]), float(backoff[1]))
        self._hs = handshake or HandshakeOptions()
        self._read_timeout = read_timeout
        self._handle_signals = handle_signals
        if isinstance(capture, (str, Path)):
            self.capture: CaptureWriter | None = CaptureWriter(capture, comment=f"client for {self.url}")
            self._own_capture = True
        else:
            self.capture = capture
            self._own_capture = False

        self._lock = threading.RLock()  # link, session, motion, writes
        self._cond = threading.Condition(threading.Lock())  # state and SIP arrival
        self._keeper_cond = threading.Condition(threading.Lock())
        self._link: Link | None = None
        self._parser: PacketParser | None = None
        self._session = 0
        self._link_state = LinkState.CONNECTING
        self._link_reason = "connecting"
        self._closing = False
        self._tracking_session: int | None = None  # the session whose SIPs update the state
        self._reader: threading.Thread | None = None
        self._keeper: threading.Thread | None = None

        self.profile: RobotProfile | None = None
        self.identity: Identity | None = None
        self.config: ConfigRecord | None = None
        self._encoder: CommandEncoder | None = None
        self._tracker: StateTracker | None = None
        self._state: RobotState | None = None
        self._sip_seq = 0
        self._last_sip_t = -math.inf
        self._last_tx_t = -math.inf
        self._motion = MotionSetpoint(refresh=refresh, command_timeout=command_timeout)
        self._counters = Counters()
        self._sip_listeners = SipListeners(self.name, on_error=lambda: self._counters.add("listener_errors"))
        self._link_events = LinkEvents(self.name)
        self._closed = False
        self._settings: dict[str, bytes] = {}  # persistent requests re-applied after a reconnect
        self._limit_requests: dict[str, float] = {}

        self._config_requests = 0
        self._last_config_request = -math.inf
        self._retry = Backoff(self._backoff[0], self._backoff[1], max_reconnect_attempts)
        self._baud_switched = False

    @classmethod
    def connect(cls, url: str, *, baud: int = 9600, profile: str | Path | RobotProfile | None = None,
                clock: Clock | None = None, command_timeout: float | None = 0.6, **options) -> "Robot":
        """Open ``url`` and run the handshake; return the connected robot.

        ``baud``: starting rate (serial links); ``profile``: a built-in name, a ``.p`` path or a
        RobotProfile to use instead of the one the robot's subtype selects; ``clock``: time source for
        every timestamp and timeout; ``command_timeout`` (s, None disables): zero velocity when the
        application stops sending velocity commands. Further options (keyword only): ``autobaud``,
        ``switch_baud``, ``params_dir``, ``capture`` (path or CaptureWriter), ``reconnect``,
        ``link_timeout`` (s without a SIP that counts as link loss, default 2), ``stale_timeout`` (s without
        a SIP after which :attr:`link_state` says STALE, default 0.5), ``heartbeat`` (s), ``refresh`` (s),
        ``backoff`` ((first, longest) s), ``max_reconnect_attempts``, ``handshake``
        (:class:`HandshakeOptions`), ``read_timeout``, ``handle_signals``, ``name``.

        Raises ConnectError (HandshakeError for the handshake) naming the step that failed, ValueError
        for bad arguments.
        """
        robot = cls(url, baud=baud, profile=profile, clock=clock, command_timeout=command_timeout, **options)
        try:
            robot._first_connect()
        except BaseException:
            robot._shutdown_threads()
            robot._close_link()
            if robot._own_capture and robot.capture is not None:
                robot.capture.close()
            raise
        return robot

    # ------------------------------------------------------------------ context manager
    def __enter__(self) -> "Robot":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        sub = self.identity.subtype if self.identity else "?"
        return f"Robot({self.url!r}, {sub}, {self._link_state.value})"

    # ------------------------------------------------------------------ sessions
    def _resolve_profile(self, identity: Identity) -> RobotProfile:
        arg = self._profile_arg
        if isinstance(arg, RobotProfile):
            return arg
        if arg is not None:
            return load_profile(arg)
        return profile_for_subtype(identity.subtype, identity.name or None, self._params_dir)

    def _open_link(self) -> Link:
        try:
            return open_link(self.url, self._base_baud, clock=self.clock, capture=self.capture,
                             read_timeout=self._read_timeout)
        except LinkError as exc:
            raise ConnectError(str(exc)) from exc

    def _first_connect(self) -> None:
        link = self._open_link()
        with self._lock:
            self._link = link
        self._run_session(link, first=True)
        if self._handle_signals:
            safety.install_signal_handlers()
        safety.register(self)
        self._link_events.clear()  # nobody can have listened to the first connection yet
        self._keeper = threading.Thread(target=self._keeper_main, name=f"aria-keeper {self.name}", daemon=True)
        self._keeper.start()

    def _run_session(self, link: Link, first: bool) -> None:
        """Handshake on ``link`` and start its reader. Raises ConnectError/LinkError on failure."""
        parser = PacketParser()
        with self._lock:
            self._session += 1
            session = self._session
            self._parser = parser
        ch = PacketChannel(link, self.clock, parser, on_packet=lambda p, t: self._on_packet(p, t, session))
        try:
            self._handshake(ch, link, session, first)
        except BaseException:
            self._end_session(session, parser)
            raise
        self._start_reader(link, parser, session)
        with self._lock:
            self._set_link_state(LinkState.CONNECTED, "handshake complete")
            self._motion.clear()
            self._last_tx_t = self.clock.now()
            self._reapply_settings()
        ident = self.identity
        log.info("%s: connected to %r (%s %s), profile %s, %d baud%s", self.name, ident.name,
                 ident.robot_type, ident.subtype, self.profile.subtype, link.baud,
                 "" if self.config else ", no CONFIG")

    def _handshake(self, ch: PacketChannel, link: Link, session: int, first: bool) -> None:
        try:
            if self._autobaud:
                autodetect_baud(ch, self._hs)
                self._base_baud = link.baud
            identity = synchronise(ch, self._hs)
            if first:
                try:
                    profile = self._resolve_profile(identity)
                except ProfileError as exc:
                    ch.command(Command.CLOSE, 1)
                    raise ConnectError(f"{self.url}: robot {identity.name!r} ({identity.subtype}): {exc}") from exc
                self.profile = profile
                self._tracker = StateTracker(profile)
            elif self.identity is not None and identity.subtype != self.identity.subtype:
                log.warning("%s: reconnected robot says subtype %r, was %r; keeping profile %s",
                            self.name, identity.subtype, self.identity.subtype, self.profile.subtype)
            self.identity = identity
            config = open_robot(ch, self._hs, on_open=lambda: self._start_tracking(session))
            if config is not None:
                self.config = config
            limits = Limits.from_robot(self.profile, self.config)
            if self._encoder is None:
                self._encoder = CommandEncoder(self.profile, limits, self.name)
            else:
                self._encoder.limits = limits
            self._baud_switched = False
            target = self.profile.switch_to_baud_rate
            if (self._switch_baud and link.supports_baud and config is not None and config.reset_baud == 2
                    and target in SERIAL_RATES and target > link.baud):
                self._baud_switched = switch_baud(ch, target, self._hs)
        except LinkError as exc:
            raise ConnectError(f"{self.url}: link failed during the handshake: {exc}") from exc
        with self._lock:
            if self._closing or session != self._session:
                raise ConnectError(f"{self.url}: closed during the handshake")

    def _end_session(self, session: int, parser: PacketParser) -> None:
        """A session's packets stop counting: marks the capture and keeps the parser's counts.

        Run by the session's reader when it stops (or by the handshake that failed), so that the
        capture's ``untrack`` marker comes after every chunk whose SIPs the state took in.
        """
        with self._lock:
            tracked = self._tracking_session == session
            if tracked:
                self._tracking_session = None
            if self._parser is parser:
                self._counters.retire_parser(parser.stats)
                self._parser = None
        if tracked and self.capture is not None:
            self.capture.mark(self.clock.now(), "untrack")

    def _start_tracking(self, session: int) -> None:
        with self._lock:
            if session != self._session:
                return
            self._tracking_session = session
        if self.capture is not None:
            self.capture.mark(self.clock.now(), f"track {self.profile.subtype}")

    def _start_reader(self, link: Link, parser: PacketParser, session: int) -> None:
        reader = threading.Thread(target=self._reader_main, args=(link, parser, session),
                                  name=f"aria-reader {self.name}", daemon=True)
        self._reader = reader
        reader.start()

    # ------------------------------------------------------------------ reader thread
    def _reader_main(self, link: Link, parser: PacketParser, session: int) -> None:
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
                    for packet in parser.feed(data, now=t):
                        self._on_packet(packet, t, session)
        finally:
            self._end_session(session, parser)

    def _on_packet(self, packet: Packet, t: float, session: int) -> None:
        """Every packet of a session (handshake and reader); only tracked ones update the state."""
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
            with self._cond:
                state = self._tracker.update_sip(record, t)
                self._state = state
                self._sip_seq += 1
                self._last_sip_t = t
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

    # ------------------------------------------------------------------ keeper thread
    def _keeper_main(self) -> None:
        period = min(0.05, self.heartbeat_interval / 4)
        while not self._closing:
            with self._keeper_cond:
                try:
                    self.clock.wait(self._keeper_cond, period)
                except TimeoutError:
                    pass
            if self._closing:
                return
            try:
                self._dispatch_events()
                state = self._link_state
                if state in _UP:
                    self._tick(self.clock.now())
                elif state is LinkState.LOST:
                    self._maybe_reconnect()
                self._dispatch_events()
            except Exception:  # noqa: BLE001 - the keeper must keep running
                log.exception("%s: keeper error", self.name)

    def _tick(self, now: float) -> None:
        silent = now - self._last_sip_t
        if silent > self.link_timeout:
            self._lost(f"no SIP for {silent:.2f} s (link timeout {self.link_timeout:g} s)", self._session)
            return
        with self._lock:
            if self._link_state not in _UP or self._closing:
                return
            if silent > self.stale_timeout and self._link_state is LinkState.CONNECTED:
                self._set_link_state(LinkState.STALE, f"no SIP for {silent:.2f} s")
            frames: list[bytes] = []
            if self._motion.expired(now):
                self._counters.add("command_timeouts")
                log.warning("%s: no motion command for %.2f s (command timeout): commanding zero velocity",
                            self.name, self._motion.command_timeout)
                frames += self._motion.hold_zero(now)
            frames += self._motion.due(now)
            if (self.config is None and self._config_requests < _CONFIG_RETRIES
                    and now - self._last_config_request >= 1.0):
                frames.append(_CONFIG_REQUEST)  # keep asking (ARIA asks again after connecting, too)
                self._config_requests += 1
                self._last_config_request = now
            if not frames and now - self._last_tx_t >= self.heartbeat_interval:
                frames.append(_PULSE)
            if frames:
                self._write(frames)

    def _maybe_reconnect(self) -> None:
        now = self.clock.now()
        if not self._reconnect:
            self._give_up("link lost and reconnect is off")
            return
        if not self._retry.due(now):
            return
        if self._retry.exhausted:
            self._give_up(f"gave up after {self._retry.attempts} reconnect attempts")
            return
        attempt = self._retry.start_attempt()
        self._counters.add("reconnect_attempts")
        old = self._reader
        if old is not None and old is not threading.current_thread():
            old.join(timeout=2.0)  # it stops after its current chunk (one read timeout at most)
        self._close_link()
        try:
            link = self._open_link()
            with self._lock:
                if self._closing:
                    link.close()
                    return
                self._link = link
            # first of all the robot stops: at the switched rate too, if it may still be there
            rates = [self.profile.switch_to_baud_rate] if self._baud_switched else []
            stop_burst(link, rates + [self._base_baud])
            self._run_session(link, first=False)
        except (ConnectError, LinkError, OSError) as exc:
            self._close_link()
            delay = self._retry.failed(self.clock.now())
            log.info("%s: reconnect attempt %d failed (%s); next in %.1f s", self.name, attempt, exc, delay)
            return
        self._counters.add("reconnects")
        self._retry.reset(self.clock.now())

    def _give_up(self, reason: str) -> None:
        with self._lock:
            if self._link_state is LinkState.CLOSED:
                return
            self._set_link_state(LinkState.CLOSED, reason)
        log.error("%s: %s", self.name, reason)
        self._closing = True
        self._close_link()
        with self._cond:
            self._cond.notify_all()

    # ------------------------------------------------------------------ link state
    def _set_link_state(self, state: LinkState, reason: str) -> None:
        # called with self._lock held; listeners run later, without any client lock (_dispatch_events)
        if state is self._link_state and reason == self._link_reason:
            return
        self._link_state = state
        self._link_reason = reason
        self._link_events.post(state, reason)
        with self._keeper_cond:
            self._keeper_cond.notify_all()

    def _dispatch_events(self) -> None:
        """Tell the link listeners about state changes (keeper thread, or the thread that closes)."""
        self._link_events.dispatch()

    def _lost(self, reason: str, session: int) -> None:
        with self._lock:
            if session != self._session or self._link_state not in _UP or self._closing:
                return
            self._session += 1  # the reader of the old session stops after its current chunk
            self._motion.clear()  # nothing resumes after a reconnect
            self._counters.add("link_losses")
            self._retry.reset(self.clock.now())
            self._set_link_state(LinkState.LOST, reason)
        log.warning("%s: link lost: %s", self.name, reason)
        with self._cond:
            self._cond.notify_all()
        with self._keeper_cond:
            self._keeper_cond.notify_all()

    def _close_link(self) -> None:
        with self._lock:
            link, self._link = self._link, None
        if link is not None:
            self._counters.add("bytes_in", link.bytes_in)
            self._counters.add("bytes_out", link.bytes_out)
            link.close()

    # ------------------------------------------------------------------ writing
    def _write(self, frames: list[bytes]) -> bool:
        """Send frames on the current link (lock held or taken). False if the link is down."""
        with self._lock:
            link = self._link
            if link is None or self._link_state not in _UP:
                return False
            try:
                t = link.write(b"".join(frames))
            except LinkError as exc:
                self._lost(f"write failed: {exc}", self._session)
                return False
            self._last_tx_t = t
            self._counters.add("commands_sent", len(frames))
            return True

    def _command(self, frames: list[bytes]) -> bool:
        self._check_open()
        with self._lock:
            if self._link_state not in _UP:
                self._counters.add("commands_dropped")
                log.debug("%s: link %s; command not sent", self.name, self._link_state.value)
                return False
            return self._write(frames)

    def _check_open(self) -> None:
        if self._closing or self._link_state is LinkState.CLOSED:
            raise RobotClosed(f"{self.name}: the client is closed ({self._link_reason})")

    def _reapply_settings(self) -> None:
        frames = list(self._settings.values())
        if self._limit_requests and self._encoder is not None:
            frames += self._encoder.limit_frames(**self._limit_requests)
        if frames:
            self._write(frames)

    # ------------------------------------------------------------------ public: state
    @property
    def link_state(self) -> LinkState:
        """Where the connection stands (CONNECTING, CONNECTED, STALE, LOST, CLOSED)."""
        return self._link_state

    @property
    def heartbeat_interval(self) -> float:
        """Longest time (s) between packets to the robot: ``heartbeat``, or a quarter of the watchdog
        time the robot's CONFIG reports if that is shorter."""
        config = self.config
        watchdog = (config.watchdog_ms or 0) / 1000.0 if config is not None else 0.0
        return min(self.heartbeat, watchdog / 4) if watchdog > 0 else self.heartbeat

    @property
    def link_reason(self) -> str:
        """Why the link is in its current state (e.g. ``no SIP for 1.02 s``)."""
        return self._link_reason

    @property
    def state(self) -> RobotState | None:
        """The latest snapshot (None only before the first SIP)."""
        return self._state

    @property
    def limits(self) -> Limits:
        """Current motion limits (SI)."""
        if self._encoder is None:
            raise RobotClosed(f"{self.name}: not connected")
        return self._encoder.limits

    @property
    def baud(self) -> int | None:
        """The link's current rate (baud), None when no link is open."""
        link = self._link
        return link.baud if link is not None else None

    @property
    def stats(self) -> ClientStats:
        """Packet and link counters (a snapshot)."""
        with self._lock:
            parser, link = self._parser, self._link
            return self._counters.snapshot(
                live_parser=parser.stats if parser is not None else None,
                live_bytes=(link.bytes_in, link.bytes_out) if link is not None else (0, 0),
                sips=self._sip_seq, clamped=self._encoder.clamped if self._encoder else 0)

    def wait_for_sip(self, timeout: float = 1.0) -> RobotState:
        """Block until the next SIP arrives (at most ``timeout`` s of the client's clock); return its state.

        Raises SipTimeout if none came (the link may be lost: see :attr:`link_state`), RobotClosed if
        the client is or gets closed.
        """
        _positive("timeout", timeout)
        with self._cond:
            seq = self._sip_seq
            end = self.clock.now() + timeout
            real_end = time.monotonic() + timeout + (float(getattr(self.clock, "real_timeout", 60.0))
                                                     if getattr(self.clock, "is_virtual", False) else 0.0)
            while self._sip_seq == seq:
                if self._closing or self._link_state is LinkState.CLOSED:
                    raise RobotClosed(f"{self.name}: the client is closed ({self._link_reason})")
                left = end - self.clock.now()
                if left <= 0 or time.monotonic() >= real_end:
                    raise SipTimeout(f"{self.name}: no SIP within {timeout:g} s (link {self._link_state.value}: "
                                     f"{self._link_reason})")
                self.clock.wait(self._cond, min(left, 0.5) if not getattr(self.clock, "is_virtual", False) else left)
            return self._state

    def add_listener(self, fn: SipListener) -> None:
        """Call ``fn(state)`` for every SIP, from the client's reader thread (the first SIPs after a
        reconnect come from the keeper thread, which runs that handshake). Keep it short; exceptions
        are logged once per listener and otherwise ignored."""
        self._sip_listeners.add(fn)

    def remove_listener(self, fn: SipListener) -> None:
        self._sip_listeners.remove(fn)

    def add_link_listener(self, fn: LinkListener) -> None:
        """Call ``fn(link_state, reason)`` whenever the link state changes (from the keeper thread, or
        the thread that closes; never with a client lock held)."""
        self._link_events.add(fn)

    def remove_link_listener(self, fn: LinkListener) -> None:
        self._link_events.remove(fn)

    # ------------------------------------------------------------------ public: motion
    def set_velocity(self, v: float, w: float = 0.0) -> tuple[float, float]:
        """Drive at ``v`` m/s and ``w`` rad/s (counter-clockwise positive). Repeat at least every
        ``command_timeout`` s or the client stops the robot. Returns the (v, w) actually commanded
        (clamped and rounded to whole mm/s and deg/s). Returns the values even if the link is down
        (then nothing is sent)."""
        self._check_open()
        enc = self._need_encoder()
        frames, v_sent, w_sent = enc.velocity(v, w)
        with self._lock:
            if self._link_state in _UP:
                now = self.clock.now()
                self._motion.set(Channel.TRANS, frames[0], "velocity", now)
                self._motion.set(Channel.ROT, frames[1], "velocity", now)
            self._command(frames)
        return v_sent, w_sent

    def set_wheel_velocities(self, left: float, right: float) -> tuple[float, float]:
        """Drive each wheel (m/s) with VEL2 (resolution: the profile's Vel2Divisor, 20 mm/s). Subject to
        the command timeout like :meth:`set_velocity`. Returns the wheel velocities commanded (m/s)."""
        self._check_open()
        enc = self._need_encoder()
        frame, (lu, ru) = enc.wheels(left, right)
        with self._lock:
            if self._link_state in _UP:
                self._motion.set_vel2(frame, self.clock.now())
            self._command([frame])
        div = self.profile.vel2_divisor / 1000.0
        return lu * div, ru * div

    def set_heading(self, theta: float) -> None:
        """Turn in place (or while translating) to the absolute heading ``theta`` (rad) of the pose frame;
        the robot takes the shorter way. A goal, not subject to the command timeout."""
        self._check_open()
        frame = self._need_encoder().heading(theta)
        with self._lock:
            if self._link_state in _UP:
                self._motion.set(Channel.ROT, frame, "goal", self.clock.now())
            self._command([frame])

    def turn_by(self, delta: float) -> None:
        """Turn by ``delta`` rad relative to the current heading (|delta| <= pi)."""
        self._check_open()
        if isinstance(delta, bool) or not isinstance(delta, (int, float)) or not math.isfinite(delta):
            raise ValueError(f"turn delta must be a finite number of radians, got {delta!r}")
        if abs(delta) > math.pi + 1e-9:
            raise ValueError(f"turn delta {delta} rad is more than half a turn; split it into several turns")
        state = self._state
        if state is None:
            raise RobotClosed(f"{self.name}: no SIP yet, heading unknown")
        self.set_heading(state.theta + delta)

    def move(self, distance: float) -> None:
        """Translate by ``distance`` m (negative backwards) with the robot's own MOVE; sent once, not
        subject to the command timeout. ``stop()`` cancels it."""
        self._check_open()
        frame = self._need_encoder().move(distance)
        with self._lock:
            if self._link_state in _UP:
                self._motion.set(Channel.TRANS, frame, "once", self.clock.now())
            self._command([frame])

    def stop(self) -> None:
        """Zero translational and rotational velocity now (VEL 0, RVEL 0), held until the next command."""
        self._check_open()
        with self._lock:
            frames = self._motion.hold_zero(self.clock.now())
            self._command(frames)

    def e_stop(self) -> None:
        """Emergency stop (ESTOP: the robot stops at maximum deceleration), then hold zero velocity."""
        self._check_open()
        with self._lock:
            frames = [encode_command(Command.ESTOP, 1)] + self._motion.hold_zero(self.clock.now())
            self._command(frames)

    def enable_motors(self, on: bool = True) -> None:
        """Enable (or disable) the motors. The firmware ignores motion commands while they are off."""
        self._check_open()
        self._command([encode_command(Command.ENABLE, 1 if on else 0)])

    def disable_motors(self) -> None:
        self.enable_motors(False)

    def set_limits(self, *, v_max: float | None = None, w_max: float | None = None, accel: float | None = None,
                   decel: float | None = None, rot_accel: float | None = None, rot_decel: float | None = None) -> Limits:
        """Set working limits on the robot (SETV, SETRV, SETA, SETRA), in m/s, rad/s, m/s^2, rad/s^2,
        clamped to the absolute limits. Re-applied after a reconnect. Returns the new limits."""
        self._check_open()
        enc = self._need_encoder()
        request = {k: v for k, v in dict(v_max=v_max, w_max=w_max, accel=accel, decel=decel,
                                         rot_accel=rot_accel, rot_decel=rot_decel).items() if v is not None}
        with self._lock:
            frames = enc.limit_frames(**request)
            self._limit_requests.update(request)
            if frames:
                self._command(frames)
            return enc.limits

    def set_sonar(self, on: bool) -> None:
        """Turn the sonar on or off (kept across reconnects)."""
        self._persistent("sonar", encode_command(Command.SONAR, 1 if on else 0))

    def request_encoders(self, on: bool = True) -> None:
        """Start (or stop) the ENCODER packet stream; counts appear in ``state.encoders``."""
        self._persistent("encoder", encode_command(Command.ENCODER, 2 if on else 0))

    def request_io(self, mode: int | str = "continuous") -> None:
        """IO packets: ``"once"`` (1), ``"continuous"`` (2) or ``"off"`` (0); they appear in ``state.io``."""
        codes = {"off": 0, "once": 1, "continuous": 2, 0: 0, 1: 1, 2: 2}
        if isinstance(mode, bool) or mode not in codes:
            raise ValueError(f"IO request mode must be 'off', 'once' or 'continuous' (0/1/2), got {mode!r}")
        code = codes[mode]
        frame = encode_command(Command.IOREQUEST, code)
        if code == 1:
            self._check_open()
            self._command([frame])
        else:
            self._persistent("io", frame)

    def send_command(self, cmd: Command | int, arg: int | tuple[int, int] | str | bytes | None = None) -> bool:
        """Send any ARCOS command as it is (wire units; no clamping, no timeout bookkeeping)."""
        frame = encode_command(cmd, arg)
        return self._command([frame])

    def _persistent(self, key: str, frame: bytes) -> None:
        self._check_open()
        with self._lock:
            self._settings[key] = frame
            self._command([frame])

    def _need_encoder(self) -> CommandEncoder:
        if self._encoder is None:
            raise RobotClosed(f"{self.name}: not connected")
        return self._encoder

    # ------------------------------------------------------------------ closing
    def close(self) -> None:
        """Stop the robot, disable its motors, CLOSE the connection and restore the port's rate.

        Idempotent and safe from any thread; never raises for a link that is already gone.
        """
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._closing = True
            link = self._link
            connected = self._link_state in _UP
        if link is not None and connected:
            try:
                link.write(VEL0 + RVEL0 + encode_command(Command.ENABLE, 0))
                if not getattr(self.clock, "is_virtual", False):
                    time.sleep(0.1)  # as ARIA: let the robot act on ENABLE 0 before CLOSE
                link.write(encode_command(Command.CLOSE, 1))
                link.drain_output()
                if self._baud_switched and link.supports_baud:
                    if not getattr(self.clock, "is_virtual", False):
                        time.sleep(0.05)  # let CLOSE go out at the switched rate before the port changes
                    link.set_baud(self._base_baud)
            except (LinkError, ValueError) as exc:
                log.warning("%s: could not send the closing commands: %s", self.name, exc)
        with self._lock:
            self._session += 1
            self._set_link_state(LinkState.CLOSED, "closed by the application")
        self._close_link()
        self._shutdown_threads()
        with self._cond:
            self._cond.notify_all()
        self._dispatch_events()
        safety.unregister(self)
        if self._own_capture and self.capture is not None:
            self.capture.close()
        log.info("%s: closed", self.name)

    def _shutdown_threads(self) -> None:
        self._closing = True
        with self._keeper_cond:
            self._keeper_cond.notify_all()
        me = threading.current_thread()
        for thread in (self._keeper, self._reader):
            if thread is not None and thread is not me and thread.is_alive():
                thread.join(timeout=2.0)
