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

Lock-step over the real protocol (the runtime's formation demo): call :meth:`Emulator.step_cycle`
repeatedly. It advances the virtual clock by exactly one SIP cycle (each open robot sends exactly
one SIP, since SIPs are on a fixed grid of the cycle) and then blocks until each robot named in
``expect`` has received that many more valid packets from its client, or the named command (the
client's reply to the SIP; a name is robust against heartbeats arriving in between). Bytes from a client are applied at the current virtual time, so the outcome does not depend
on thread timing. :meth:`Emulator.mark` and :meth:`Emulator.wait_packets` do the same by hand.

Endpoints: ``"inproc"`` (``emu://NAME``), ``"pty"`` (``/dev/pts/N``, or a stable symlink in
``link_dir``) or ``"tcp"`` (``socket://127.0.0.1:PORT``, ports ``tcp_port``, ``tcp_port + 1``, ...;
``tcp_port=0`` picks free ports). One I/O thread serves every pty and socket; in real time it also
steps the world, waking only when a SIP or another event is due, or bytes arrive.

``baud_sensitive=True`` makes a pty or ``emu://`` link garble every byte while the client's baud rate
differs from the firmware's (9600 at power-on and after CLOSE, changed by HOSTBAUD): for testing baud
switching and autodetection. By default baud rates are harmless.
"""
from __future__ import annotations

import os
import threading
from dataclasses import dataclass
from typing import Iterable, Mapping, Optional, Sequence, Union

from ..clock import RealClock, VirtualClock
from ..profiles import RobotProfile
from .endpoints import Endpoint, InProcessEndpoint
from .faults import FaultSpec
from .firmware import FirmwareSettings
from .ioloop import MAX_WAIT_S, IoLoop
from .motion import MotionNoise
from .pty_endpoint import PtyEndpoint
from .tcp_endpoint import DEFAULT_PORT, TcpEndpoint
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


class Emulator:
    """Emulated robots on endpoints, stepped by a thread (real clock) or by the caller (virtual clock)."""

    def __init__(self, robots: Iterable[Union[str, RobotProfile, RobotSpec]] = ("p3dx-sh",),
                 endpoint: Union[str, Sequence[str]] = "inproc", *, clock: RealClock | VirtualClock | None = None,
                 faults: Union[FaultSpec, str, None] = None, seed: int = 0, walls: Iterable[Segment | Sequence[float]] = (),
                 tcp_host: str = "127.0.0.1", tcp_port: int = DEFAULT_PORT, link_dir: Optional[str] = None,
                 inproc_prefix: str = "", baud_sensitive: bool = False, start: bool = True) -> None:
        specs = [r if isinstance(r, RobotSpec) else RobotSpec(r) for r in robots]
        kinds = [endpoint] * len(specs) if isinstance(endpoint, str) else list(endpoint)
        if len(kinds) != len(specs):
            raise ValueError(f"{len(kinds)} endpoint kinds given for {len(specs)} robots")
        for k in kinds:
            if k not in ENDPOINT_KINDS:
                raise ValueError(f"unknown endpoint kind {k!r}: use one of {', '.join(ENDPOINT_KINDS)}")
        self.world = World(clock, walls, seed)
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

    def now(self) -> float:
        return self.clock.now()

    # ------------------------------------------------------------------ virtual time
    @property
    def cycle_s(self) -> float:
        """The shortest SIP cycle among the robots (s)."""
        return min(r.firmware.cycle_s for r in self.world.robots.values())

    def advance(self, dt: float) -> float:
        """Virtual clock: run the world ``dt`` s forward (event by event); returns the new time (s)."""
        return self.world.advance(dt)

    def mark(self) -> dict[str, int]:
        """Valid packets received so far per robot (for :meth:`wait_packets`)."""
        return self.world.packet_counts()

    def wait_packets(self, expect: Union[int, str, Mapping[str, Union[int, str]]], since: Mapping[str, int],
                     timeout: float = 5.0) -> None:
        """Block until each robot heard back from its client since ``since`` (a :meth:`mark`).

        ``expect`` per robot (a mapping by name, or one value for every robot): an int ``k`` waits for ``k``
        more valid packets; a command name (``"VEL"``) waits until that command arrived. Raises TimeoutError
        after ``timeout`` wall-clock seconds.
        """
        if not isinstance(expect, Mapping):
            expect = {name: expect for name in self.world.robots}
        robots = self.world.robots

        def met(name: str, want: Union[int, str]) -> bool:
            fw = robots[name].firmware
            base = since.get(name, 0)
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

        if not self.world.wait_until(lambda: all(met(n, w) for n, w in expect.items()), timeout):
            have = self.mark()
            short = {n: f"{have[n] - since.get(n, 0)} packets (wanted {w!r})" for n, w in expect.items()
                     if not met(n, w)}
            raise TimeoutError(f"clients' replies did not arrive within {timeout} s: {short}")

    def step_cycle(self, expect: Union[int, str, Mapping[str, Union[int, str]], None] = None,
                   timeout: float = 5.0) -> float:
        """Virtual clock: advance one SIP cycle, then wait for ``expect`` per robot (packets or a command
        name, see :meth:`wait_packets`; None waits for nothing). Returns the new time (s)."""
        since = self.mark()
        t = self.advance(self.cycle_s)
        if expect:
            self.wait_packets(expect, since, timeout)
        return t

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


__all__ = ["ENDPOINT_KINDS", "Emulator", "RobotSpec"]
