"""The emulator as a whole: a world of robots, each on its own endpoint, run in real or virtual time.

Real time (the default)::

    with Emulator(["amigo-sh", "p3dx-sh", "p3dx-sh"], endpoint="pty") as emu:
        for robot in emu.robots:
            print(robot.name, robot.url)        # p3dx-sh-2 /dev/pts/7
        ...                                     # clients open the URLs; a thread runs the world

Virtual time, in-process, faster than real time and reproducible::

    clock = VirtualClock()
    emu = Emulator([RobotSpec("amigo-sh", name="leader")], clock=clock)
    port = serial.serial_for_url("emu://leader", timeout=0.1)   # the client's side
    emu.advance(0.5)                   # time moves only when the harness says so
    emu.step_cycle(expect=1)           # one SIP cycle, then wait until every robot got >= 1 packet back
    emu.step_cycle(expect="VEL")       # ... or until every robot received a VEL
    emu.step_cycle(expect_bytes=1)     # ... or any byte (a reply that faults corrupted still counts)
    r = emu.step_cycle(expect=1, timeout=0.5)   # never raises: r.t, r.complete, r.missing, r.packets, ...

Lock-step over the real protocol (the runtime's formation demo): call :meth:`Emulator.step_cycle`
repeatedly. It advances the virtual clock by exactly one SIP cycle (each open robot sends exactly
one SIP, since SIPs are on a fixed grid of the cycle) and then waits until each robot named in
``expect`` has received that many more valid packets from its client, or the named command (the
client's reply to the SIP; a name is robust against heartbeats arriving in between), and/or
``expect_bytes`` more bytes (which a reply destroyed by byte faults still delivers). The wait is
bounded by ``timeout`` wall-clock seconds, skips robots whose cable is pulled, and never raises: the
:class:`CycleResult` says what arrived and what did not. Bytes from a client are applied at the
current virtual time, so the outcome does not depend on thread timing. :meth:`Emulator.mark` /
:meth:`Emulator.wait_packets` and :meth:`Emulator.byte_mark` / :meth:`Emulator.wait_bytes` do the same
by hand.

A harness that drives its clients' replies itself (the formation runtime) uses the pieces:
:meth:`Emulator.advance_to_next_sip` (every advance ends exactly on a SIP instant),
``emu[name].next_sip_s``, ``emu[name].bytes_to_client`` (a client that has read this many bytes has
seen everything), ``emu[name].bytes_from_client``, ``emu[name].plugged``, :meth:`Emulator.unplug` /
:meth:`Emulator.replug` by name, ``emu[name].true_velocity``. Clients that block on the virtual clock
while they connect (a handshake waits for replies with timeouts in virtual time) are run with
:meth:`Emulator.call_advancing`, which advances the clock in small steps until they return::

    done = emu.call_advancing({n: (lambda u=u: Robot.connect(u, clock=clock)) for n, u in emu.urls.items()})
    robots = done.results              # {name: Robot}; done.errors and done.unfinished say what failed

Endpoints: ``"inproc"`` (``emu://NAME``), ``"pty"`` (``/dev/pts/N``, or a stable symlink in
``link_dir``) or ``"tcp"`` (``socket://127.0.0.1:PORT``, ports ``tcp_port``, ``tcp_port + 1``, ...;
``tcp_port=0`` picks free ports). One I/O thread serves every pty and socket; in real time it also
steps the world, waking only when a SIP or another event is due, or bytes arrive.

``baud_sensitive=True`` makes a pty or ``emu://`` link garble every byte while the client's baud rate
differs from the firmware's (9600 at power-on and after CLOSE, changed by HOSTBAUD): for testing baud
switching and autodetection. By default baud rates are harmless.
"""
from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Generic, Hashable, Iterable, Mapping, Optional, Sequence, TypeVar, Union

from ..clock import RealClock, VirtualClock
from ..profiles import RobotProfile
from .endpoints import Endpoint, InProcessEndpoint
from .faults import FaultSpec
from .firmware import FirmwareSettings
from .ioloop import MAX_WAIT_S, IoLoop
from .motion import MotionNoise
from .pty_endpoint import PtyEndpoint
from .tcp_endpoint import DEFAULT_PORT, TcpEndpoint
from .sonar import SonarModel
from .walls import Segment
from .world import EmulatedRobot, World

ENDPOINT_KINDS = ("inproc", "pty", "tcp")


@dataclass
class RobotSpec:
    """One robot to emulate: profile (built-in name, .p path or RobotProfile), name, true start pose
    (x m, y m, th rad), optional motion noise, firmware settings and link faults (overriding the
    emulator-wide ``faults``)."""

    profile: Union[str, RobotProfile] = "p3dx-sh"
    name: Optional[str] = None
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    noise: Optional[MotionNoise] = None
    settings: Optional[FirmwareSettings] = None
    faults: Union[FaultSpec, str, None] = None


Expect = Union[int, str, Mapping[str, Union[int, str]]]
"""What to wait for from clients: an int (that many more valid packets), a command name (that command), or
a mapping ``{robot name: int or name}``; one value applies to every robot."""

K = TypeVar("K", bound=Hashable)


@dataclass(frozen=True)
class CycleResult:
    """What one :meth:`Emulator.step_cycle` did, per robot (by name).

    ``t`` is the virtual time after the cycle (s). ``sips`` the SIPs each robot sent during it (1 for an
    open robot, 0 for a closed one); ``packets``, ``rejected`` and ``bytes`` what each robot received from
    its client from the start of the cycle to the end of the wait (valid packets; packets thrown away for a
    bad checksum or as no valid command; bytes, after the link's faults). ``missing`` names each robot
    whose expectation was not met within the timeout, with what it still lacked; ``skipped`` the robots not
    waited for because their cable is pulled. ``waited_s`` is the wall-clock time spent waiting (s).
    """

    t: float
    sips: dict[str, int]
    packets: dict[str, int]
    rejected: dict[str, int]
    bytes: dict[str, int]
    missing: dict[str, str] = field(default_factory=dict)
    skipped: tuple[str, ...] = ()
    waited_s: float = 0.0

    @property
    def complete(self) -> bool:
        """True when every robot waited for got what was expected within the timeout."""
        return not self.missing


@dataclass
class AdvancingCalls(Generic[K]):
    """The outcome of :meth:`Emulator.call_advancing`, by the keys of the calls given.

    ``results`` holds the return value of each call that returned, ``errors`` the exception of each call
    that raised, ``unfinished`` (in the calls' order) those still running when the timeout passed (their
    daemon threads are left to end by themselves). Results are in the order of the calls, not of completion.
    """

    results: dict[K, Any] = field(default_factory=dict)
    errors: dict[K, BaseException] = field(default_factory=dict)
    unfinished: list[K] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """True when every call returned."""
        return not self.errors and not self.unfinished


class Emulator:
    """Emulated robots on endpoints, stepped by a thread (real clock) or by the caller (virtual clock)."""

    def __init__(self, robots: Iterable[Union[str, RobotProfile, RobotSpec]] = ("p3dx-sh",),
                 endpoint: Union[str, Sequence[str]] = "inproc", *, clock: RealClock | VirtualClock | None = None,
                 faults: Union[FaultSpec, str, None] = None, seed: int = 0, walls: Iterable[Segment | Sequence[float]] = (),
                 tcp_host: str = "127.0.0.1", tcp_port: int = DEFAULT_PORT, link_dir: Optional[str] = None,
                 inproc_prefix: str = "", baud_sensitive: bool = False, start: bool = True,
                 sonar: SonarModel | None = None) -> None:
        specs = [r if isinstance(r, RobotSpec) else RobotSpec(r) for r in robots]
        kinds = [endpoint] * len(specs) if isinstance(endpoint, str) else list(endpoint)
        if len(kinds) != len(specs):
            raise ValueError(f"{len(kinds)} endpoint kinds given for {len(specs)} robots")
        for k in kinds:
            if k not in ENDPOINT_KINDS:
                raise ValueError(f"unknown endpoint kind {k!r}: use one of {', '.join(ENDPOINT_KINDS)}")
        self.world = World(clock, walls, seed, sonar)
        self.clock = self.world.clock
        default_faults = FaultSpec.parse(faults) if isinstance(faults, str) else faults
        self._loop: Optional[IoLoop] = None
        self._planned_wake = 0.0
        self._closed = False
        self._started = False
        self.endpoints: dict[str, Endpoint] = {}
        tcp_index = 0
        for spec, kind in zip(specs, kinds):
            robot = self.world.add_robot(spec.profile, spec.name, spec.pose, spec.noise, spec.settings,
                                         spec.faults if spec.faults is not None else default_faults)
            if robot.firmware.simulator and kind != "tcp":
                raise ValueError(f"robot {robot.name!r}: the amrisim personality serves TCP only (endpoint 'tcp', "
                                 f"not {kind!r}), as the simulator does")
            if kind == "inproc":
                ep: Endpoint = InProcessEndpoint(inproc_prefix + robot.name)
            elif kind == "pty":
                ep = PtyEndpoint(os.path.join(link_dir, robot.name) if link_dir else None)
            else:
                ep = TcpEndpoint(tcp_host, tcp_port + tcp_index if tcp_port else 0)
                tcp_index += 1
            robot.endpoint = ep
            robot.channel.baud_sensitive = baud_sensitive
            self.endpoints[robot.name] = ep
        if start:
            self.start()

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        """Open the endpoints and start the I/O / real-time thread (when one is needed)."""
        if self._started:
            return
        self._started = True
        needs_thread = not self.world.virtual or any(ep.kind != "inproc" for ep in self.endpoints.values())
        if needs_thread:
            self._loop = IoLoop(None if self.world.virtual else self._tick)
            if not self.world.virtual:
                self.world.on_receive = self._on_receive
        try:
            for name, ep in self.endpoints.items():
                ep.attach(self.world[name].channel, self.world.lock, self._loop)
                ep.start()
        except BaseException:
            self.close()
            raise
        if self._loop is not None:
            self._loop.start()

    def close(self) -> None:
        """Stop the thread and close every endpoint (ptys and sockets go away). Idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._loop is not None:
            self._loop.stop()
        with self.world.lock:
            for ep in self.endpoints.values():
                ep.close()
        self.world.on_receive = None

    def __enter__(self) -> "Emulator":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def error(self) -> BaseException | None:
        """An exception that stopped the emulator's thread, if any."""
        return self._loop.error if self._loop is not None else None

    # ------------------------------------------------------------------ robots
    @property
    def robots(self) -> list[EmulatedRobot]:
        return list(self.world.robots.values())

    def __getitem__(self, name: str) -> EmulatedRobot:
        return self.world[name]

    @property
    def urls(self) -> dict[str, str]:
        """``{robot name: URL or device path for serial.serial_for_url}``."""
        return {name: ep.url for name, ep in self.endpoints.items()}

    def true_poses(self) -> dict[str, tuple[float, float, float]]:
        """``{name: (x m, y m, th rad)}``, world frame (pass ``emulator.true_poses`` to the camera)."""
        return self.world.true_poses()

    def true_velocities(self) -> dict[str, tuple[float, float]]:
        """``{name: (v m/s, w rad/s)}``: every robot's true velocity (:attr:`EmulatedRobot.true_velocity`)."""
        with self.world.lock:
            return {name: r.true_velocity for name, r in self.world.robots.items()}

    def unplug(self, name: str) -> None:
        """Pull robot ``name``'s cable: its port disappears (the pty closes, the socket stops listening, an
        ``emu://`` port raises SerialException), bytes in flight are lost. No-op when already unplugged."""
        self.world[name].unplug()

    def replug(self, name: str) -> None:
        """Plug robot ``name``'s cable back in (a pty comes back under a new device name, or the same
        ``link_dir`` symlink). No-op when plugged. The robot itself ran on meanwhile (its watchdog stopped it)."""
        self.world[name].replug()

    def now(self) -> float:
        """The emulator's clock (s)."""
        return self.clock.now()

    # ------------------------------------------------------------------ virtual time
    @property
    def cycle_s(self) -> float:
        """The shortest SIP cycle among the robots (s)."""
        return min(r.firmware.cycle_s for r in self.world.robots.values())

    def advance(self, dt: float) -> float:
        """Virtual clock: run the world ``dt`` s forward (event by event); returns the new time (s)."""
        return self.world.advance(dt)

    def next_sip_time(self, names: Iterable[str] | None = None) -> float:
        """The earliest time (s, the emulator's clock) at which one of the robots (every robot, or those named)
        sends its next SIP; inf when none of them is streaming."""
        robots = self.world.robots
        with self.world.lock:
            return min((robots[n].next_sip_s for n in (robots if names is None else names)), default=math.inf)

    def advance_to_next_sip(self, until: float | None = None) -> float:
        """Virtual clock: advance to the next SIP instant of any robot, so that the clients read their SIPs at
        that very time; one SIP cycle (:attr:`cycle_s`) when no robot is streaming or a SIP is due now.
        ``until`` (s, absolute) caps the advance. Returns the new time (s)."""
        now = self.clock.now()
        dt = self.next_sip_time() - now
        if not (math.isfinite(dt) and dt > 1e-9):
            dt = self.cycle_s
        if until is not None:
            dt = min(dt, until - now)
        return self.advance(dt)

    def advance_until(self, done: Callable[[], bool], step_s: float = 0.01, timeout_s: float = 30.0,
                      pause_s: float = 0.0005) -> bool:
        """Virtual clock: advance in steps of ``step_s`` (s of virtual time) until ``done()`` is true, pausing
        ``pause_s`` of wall time after each step so that client threads waiting on the clock can react.

        For a client that needs time to pass while it talks to a robot (a handshake waits for replies with
        timeouts on the virtual clock). ``done`` is called without the world's lock, before every step.
        Returns True once ``done()`` is true, False when ``timeout_s`` of wall time passed first: it never
        hangs. The virtual time at which it ends depends on thread timing; step on to a fixed instant
        (:meth:`advance_to_next_sip` with ``until``) before anything that must be reproducible.
        """
        return self._advance_until(done, step_s, timeout_s, lambda: time.sleep(pause_s))

    def call_advancing(self, calls: Mapping[K, Callable[[], Any]], step_s: float = 0.01,
                       timeout_s: float = 30.0, pause_s: float = 0.0005) -> AdvancingCalls[K]:
        """Virtual clock: run each callable in its own (daemon) thread while advancing the clock in steps of
        ``step_s`` (virtual s) until all of them have returned or raised, or ``timeout_s`` of wall time passed.

        Typically a client's connect, ``{name: lambda: Robot.connect(url, clock=clock)}`` (the emulator does
        not know the client: any callable will do). After each step every call still running gets up to
        ``pause_s`` of wall time to go on. Never raises for a call: see :class:`AdvancingCalls`.
        """
        keys = list(calls)
        out: AdvancingCalls[K] = AdvancingCalls()
        got: dict[K, Any] = {}

        def run(key: K, fn: Callable[[], Any]) -> None:
            try:
                got[key] = fn()
            except BaseException as exc:  # noqa: BLE001 - handed back to the caller
                out.errors[key] = exc

        threads = {k: threading.Thread(target=run, args=(k, calls[k]), daemon=True, name=f"emu-call-{k}")
                   for k in keys}
        for th in threads.values():
            th.start()

        def pause() -> None:
            for th in threads.values():
                th.join(pause_s)

        self._advance_until(lambda: not any(th.is_alive() for th in threads.values()), step_s, timeout_s, pause)
        out.results = {k: got[k] for k in keys if k in got}
        out.errors = {k: out.errors[k] for k in keys if k in out.errors}
        out.unfinished = [k for k in keys if threads[k].is_alive()]
        return out

    def _advance_until(self, done: Callable[[], bool], step_s: float, timeout_s: float,
                       pause: Callable[[], None]) -> bool:
        if step_s <= 0:
            raise ValueError(f"step_s must be positive ({step_s} s)")
        deadline = time.monotonic() + timeout_s
        while not done():
            if time.monotonic() > deadline:
                return False
            self.advance(step_s)
            pause()
        return True

    def mark(self) -> dict[str, int]:
        """Valid packets received so far per robot (for :meth:`wait_packets`)."""
        return self.world.packet_counts()

    def byte_mark(self) -> dict[str, int]:
        """Bytes received from its client so far per robot (``bytes_from_client``, for :meth:`wait_bytes`)."""
        with self.world.lock:
            return {name: r.bytes_from_client for name, r in self.world.robots.items()}

    def _expect_map(self, expect: Any) -> dict[str, Any]:
        if expect is None:
            return {}
        if isinstance(expect, Mapping):
            unknown = [n for n in expect if n not in self.world.robots]
            if unknown:
                raise KeyError(f"no robot named {', '.join(map(repr, unknown))} in this emulator")
            return dict(expect)
        return {name: expect for name in self.world.robots}

    def _packets_met(self, name: str, want: Union[int, str], base: int) -> bool:
        fw = self.world.robots[name].firmware
        if isinstance(want, str):
            if fw.stats.packets <= base:
                return False
            for c in reversed(fw.log):
                if c.seq <= base:
                    return False
                if c.name == want:
                    return True
            return False
        return fw.stats.packets >= base + want

    def wait_packets(self, expect: Expect, since: Mapping[str, int], timeout: float = 5.0) -> None:
        """Block until each robot heard back from its client since ``since`` (a :meth:`mark`).

        ``expect`` per robot (a mapping by name, or one value for every robot): an int ``k`` waits for ``k``
        more valid packets; a command name (``"VEL"``) waits until that command arrived. Raises TimeoutError
        after ``timeout`` wall-clock seconds (:meth:`step_cycle` and :meth:`wait_bytes` report instead).
        """
        want = self._expect_map(expect)

        def met(name: str) -> bool:
            return self._packets_met(name, want[name], since.get(name, 0))

        if not self.world.wait_until(lambda: all(met(n) for n in want), timeout):
            have = self.mark()
            short = {n: f"{have[n] - since.get(n, 0)} packets (wanted {w!r})" for n, w in want.items()
                     if not met(n)}
            raise TimeoutError(f"clients' replies did not arrive within {timeout} s: {short}")

    def wait_bytes(self, expect: Union[int, Mapping[str, int]], since: Mapping[str, int],
                   timeout: float = 5.0) -> dict[str, int]:
        """Wait until each robot received ``expect`` more bytes from its client (``bytes_from_client``) since
        ``since`` (a :meth:`byte_mark`); ``expect`` is one count for every robot or ``{name: count}``.

        At most ``timeout`` wall-clock seconds; never raises on timeout. Returns ``{name: bytes still missing}``
        for the robots short of their count (empty when everything arrived). Counting bytes rather than
        packets sees a reply that byte faults turned into an invalid packet.
        """
        want = self._expect_map(expect)
        robots = self.world.robots

        def short() -> dict[str, int]:
            return {n: k for n, k in ((n, since.get(n, 0) + w - robots[n].bytes_from_client) for n, w in want.items())
                    if k > 0}

        self.world.wait_until(lambda: not short(), timeout)
        with self.world.lock:
            return short()

    def step_cycle(self, expect: Optional[Expect] = None, timeout: float = 5.0, *,
                   expect_bytes: Union[int, Mapping[str, int], None] = None) -> CycleResult:
        """Virtual clock: advance one SIP cycle (:attr:`cycle_s`), then wait for the clients' replies.

        ``expect``: valid packets or a command name per robot, as for :meth:`wait_packets` (None: no packets
        expected); ``expect_bytes``: a count of bytes per robot, as for :meth:`wait_bytes` (a reply destroyed
        by byte faults still arrives as bytes). Both count from the start of the cycle. Robots whose cable is
        pulled at the end of the advance are not waited for (nothing can arrive from them). The wait ends when
        everything expected arrived or after ``timeout`` wall-clock seconds, whichever comes first; it never
        raises on a timeout and never hangs. Returns a :class:`CycleResult` (``result.t`` is the new time, s;
        ``result.complete`` False and ``result.missing`` when something did not arrive).
        """
        packets_want = self._expect_map(expect)
        bytes_want = self._expect_map(expect_bytes)
        robots = self.world.robots
        with self.world.lock:
            p0 = {n: r.firmware.stats.packets for n, r in robots.items()}
            m0 = {n: _rejected(r) for n, r in robots.items()}
            b0 = {n: r.bytes_from_client for n, r in robots.items()}
            s0 = {n: r.firmware.stats.sips for n, r in robots.items()}
        t = self.advance(self.cycle_s)
        with self.world.lock:
            skipped = tuple(n for n in robots if (n in packets_want or n in bytes_want) and not robots[n].plugged)

        def lacking(name: str) -> str:
            r = robots[name]
            parts = []
            if name in packets_want and not self._packets_met(name, packets_want[name], p0[name]):
                w = packets_want[name]
                got = r.firmware.stats.packets - p0[name]
                parts.append(f"command {w} ({got} packets)" if isinstance(w, str) else f"{w} packets (got {got})")
            if name in bytes_want and r.bytes_from_client - b0[name] < bytes_want[name]:
                parts.append(f"{bytes_want[name]} bytes (got {r.bytes_from_client - b0[name]})")
            return ", ".join(parts)

        waited = [n for n in robots if (n in packets_want or n in bytes_want) and n not in skipped]
        wall0 = time.monotonic()
        if waited:
            self.world.wait_until(lambda: not any(lacking(n) for n in waited), timeout)
        waited_s = time.monotonic() - wall0
        with self.world.lock:
            missing = {n: why for n, why in ((n, lacking(n)) for n in waited) if why}
            return CycleResult(
                t=t,
                sips={n: r.firmware.stats.sips - s0[n] for n, r in robots.items()},
                packets={n: r.firmware.stats.packets - p0[n] for n, r in robots.items()},
                rejected={n: _rejected(r) - m0[n] for n, r in robots.items()},
                bytes={n: r.bytes_from_client - b0[n] for n, r in robots.items()},
                missing=missing, skipped=skipped, waited_s=waited_s)

    # ------------------------------------------------------------------ real time
    def _tick(self) -> float:
        clock = self.clock
        self.world.step_to(clock.now())
        delay = self.world.next_due() - clock.now()
        self._planned_wake = clock.now() + min(max(delay, 0.0), MAX_WAIT_S)
        return delay

    def _on_receive(self) -> None:
        # a command may have moved the next event earlier (OPEN starts SIPs, the watchdog re-arms)
        loop = self._loop
        if loop is not None and self.world.next_due() < self._planned_wake - 0.0005:
            loop.wake()

    def run_forever(self, stop: threading.Event | None = None) -> None:
        """Block until ``stop`` is set (real time: the thread does the work)."""
        stop = stop or threading.Event()
        while not stop.wait(0.5):
            if self.error is not None:
                raise RuntimeError("the emulator's thread failed") from self.error


def _rejected(robot: EmulatedRobot) -> int:
    fw = robot.firmware
    return fw.parser.stats.bad_checksum + fw.stats.malformed


__all__ = ["AdvancingCalls", "CycleResult", "ENDPOINT_KINDS", "Emulator", "Expect", "RobotSpec"]
