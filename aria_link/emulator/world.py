"""The emulated world: robots (firmware + motion model + link), walls, one clock, one lock.

>>> from aria_link.clock import VirtualClock
>>> world = World(VirtualClock())
>>> leader = world.add_robot("amigo-sh", name="leader", pose=(0.0, 0.0, 0.0))
>>> world.advance(1.0)
>>> world.true_poses()["leader"]
(0.0, 0.0, 0.0)

Time: every robot is integrated up to a time with :meth:`World.step_to`. With a
:class:`~aria_link.clock.VirtualClock`, :meth:`World.advance` moves the clock forward event by event
(SIPs, watchdog expiries, delayed bytes, unplug edges) and steps the world, so a harness runs as fast
as it likes and reproducibly. With a real clock the :class:`~aria_link.emulator.runner.Emulator`'s
thread steps the world. Bytes from a client are applied at the clock's current time, after the
robot has been integrated up to it.

Ground truth: :meth:`World.true_poses` gives ``{name: (x m, y m, th rad)}`` in the world frame, the
callable the emulated ceiling camera (:mod:`aria_link.emulator.camera`) takes; ``world.now`` its clock.
"""
from __future__ import annotations

import math
import random
import threading
import time
from dataclasses import dataclass
from typing import Callable, Iterable, Mapping, Optional, Sequence

from ..clock import RealClock, VirtualClock
from ..profiles import RobotProfile, load_profile
from .channel import Channel
from .endpoints import Endpoint
from .faults import FaultSpec
from .firmware import TIME_EPS, Firmware, FirmwareSettings, ReceivedCommand
from .motion import DiffDrive, MotionNoise
from .sonar import SonarModel, sonar_range
from .walls import Segment, Walls

#: Two bodies (or a body and a wall) that touched stay in contact until they are this far apart (m).
CONTACT_RELEASE_M = 0.01


@dataclass(frozen=True)
class Contact:
    """A robot touched something at time ``t`` (s): ``other`` is another robot's name or ``"wall"``."""

    t: float
    robot: str
    other: str


class EmulatedRobot:
    """One robot of the world: :attr:`body` (motion model), :attr:`firmware`, :attr:`channel` (its link).

    Create through :meth:`World.add_robot`.
    """

    def __init__(self, world: "World", name: str, profile: RobotProfile, pose: tuple[float, float, float],
                 noise: MotionNoise | None, settings: FirmwareSettings | None, faults: FaultSpec | None,
                 seed: int) -> None:
        self.world = world
        self.name = name
        self.profile = profile
        self.body = DiffDrive(profile, pose, noise)
        self.start_pose = pose
        self.t = world.clock.now()
        self.channel = Channel(name, self._receive, world.clock.now, faults, seed)
        self.sonar_rng = random.Random(f"aria-emu-sonar:{seed}:{name}")
        self.firmware = Firmware(profile, self.body, name, self.channel.to_client, settings, self._sonar_range,
                                 power_on_s=self.t, hang_up=self.channel.hang_up)
        self.channel.robot_baud = lambda: self.firmware.baud
        self.channel.on_client_left = self._client_left
        self.endpoint: Optional[Endpoint] = None

    # ------------------------------------------------------------------ views
    @property
    def true_pose(self) -> tuple[float, float, float]:
        """Where the robot really is: (x m, y m, th rad in [-pi, pi)), world frame."""
        b = self.body
        return (b.x, b.y, b.th)

    @property
    def odometry(self) -> tuple[float, float, float]:
        """The firmware's odometry (x m, y m, continuous th rad) before wire rounding and wrapping."""
        b = self.body
        return (b.ox, b.oy, b.oth)

    @property
    def commands(self) -> list[ReceivedCommand]:
        """Every command the robot decoded, with its time, oldest first (a copy)."""
        with self.world.lock:
            return list(self.firmware.log)

    @property
    def packets_received(self) -> int:
        """Valid packets received since power-on."""
        return self.firmware.stats.packets

    @property
    def true_velocity(self) -> tuple[float, float]:
        """What the robot really does: (v m/s forward, w rad/s counter-clockwise), the motion model's servo
        velocities (the wheels' common and differential speed, before wheel slip; (0, 0) when it stands)."""
        b = self.body
        return (b.v, b.w)

    @property
    def next_sip_s(self) -> float:
        """When (s, the world's clock) this robot sends its next SIP; inf while it is not streaming (closed).

        SIPs are on a fixed grid of the SIP cycle counted from power-on, so the value only moves forward.
        """
        return self.firmware.next_sip_s

    @property
    def plugged(self) -> bool:
        """False while the robot's cable is pulled (:meth:`unplug`, or an ``unplug=`` fault): nothing passes."""
        return self.channel.plugged

    @property
    def bytes_from_client(self) -> int:
        """Bytes received from the client since power-on, as they reached the firmware (after the link's faults:
        dropped bytes are not counted, corrupted ones are; bytes written while unplugged are lost, not counted).
        A wait in bytes rather than packets sees a client's reply even when faults make it an invalid packet."""
        return self.channel.stats.bytes_up

    @property
    def bytes_to_client(self) -> int:
        """Bytes handed to the client's side of the link since power-on (after the link's faults; bytes sent
        while nobody listened or the cable was pulled are not counted). A client that has read this many bytes
        has seen everything the robot sent."""
        return self.channel.stats.bytes_down

    @property
    def url(self) -> str:
        """What a client passes to ``serial.serial_for_url`` to reach this robot."""
        if self.endpoint is None:
            raise ValueError(f"robot {self.name!r} has no endpoint")
        return self.endpoint.url

    def unplug(self) -> None:
        """Pull the robot's cable: its endpoint goes away (the pty closes, the socket stops listening)."""
        with self.world.lock:
            self.channel.unplug()

    def replug(self) -> None:
        """Plug it back in (a pty comes back under a new device name, or the same ``link`` symlink)."""
        with self.world.lock:
            self.channel.replug()

    def set_pose(self, x: float, y: float, th: float) -> None:
        """Move the robot (its true pose, m and rad) without touching its odometry (a kidnapping)."""
        with self.world.lock:
            self.body.x, self.body.y, self.body.th = float(x), float(y), float(th)

    # ------------------------------------------------------------------ time
    def next_due(self) -> float:
        return min(self.firmware.next_due(), self.channel.next_due(self.t))

    def advance_to(self, t: float) -> None:
        """Integrate the robot up to ``t`` (s), running the firmware's due events on the way."""
        fw, ch = self.firmware, self.channel
        for _ in range(1_000_000):
            due = min(fw.next_due(), ch.next_due(self.t))
            target = min(t, due)
            if target > self.t:
                self.body.step(target - self.t)
                self.t = target
            if due > t + TIME_EPS:
                return
            now = max(due, self.t)
            ch.pump(now)
            fw.on_time(now)

    def _sonar_range(self, x: float, y: float, th: float) -> float:
        """One transducer's reading (m) at (x, y) facing ``th`` (world frame): walls and the other robots."""
        w = self.world
        bodies = [(r.body.x, r.body.y, r.body.radius_m) for r in w.robots.values() if r is not self]
        return sonar_range(w.sonar, x, y, th, w.walls.segments, bodies, self.sonar_rng)

    def _blocked(self, x0: float, y0: float, x: float, y: float, radius: float) -> bool:
        """The motion model's collision test: is this robot's disc moving from (x0, y0) to (x, y) (m) blocked by
        a wall or another robot it does not already overlap? A new touch is a contact (:attr:`World.contacts`)."""
        w = self.world
        inner = radius * 0.999
        hit = False
        if w.walls and w.walls.collides(x, y, radius) and not w.walls.collides(x0, y0, inner):
            w._touch(self, None)
            hit = True
        for other in w.robots.values():
            if other is self:
                continue
            reach = radius + other.body.radius_m
            ox, oy = other.body.x, other.body.y
            if math.hypot(ox - x, oy - y) < reach and math.hypot(ox - x0, oy - y0) >= inner + other.body.radius_m:
                w._touch(self, other)
                hit = True
        return hit

    def _receive(self, data: bytes, now: float) -> None:
        # called by the channel with the world lock held
        self.advance_to(now)
        self.firmware.receive(data, now)
        self.world._received()

    def _client_left(self) -> None:
        # called by the channel with the world lock held: the simulator resets its robot
        if self.firmware.simulator:
            now = self.world.clock.now()
            self.advance_to(now)
            self.firmware.reset(self.start_pose, now)


class World:
    """Robots on one clock, with optional walls (a rectangle and/or segments, m) for sonar and collisions.

    ``clock`` defaults to real time. All state is guarded by :attr:`lock` (re-entrant).
    """

    def __init__(self, clock: RealClock | VirtualClock | None = None,
                 walls: Iterable[Segment | Sequence[float]] = (), seed: int = 0,
                 sonar: SonarModel | None = None) -> None:
        self.clock = clock or RealClock()
        self.walls = Walls(walls)
        self.seed = seed
        #: the sonar physics of every robot (cone, grazing incidence, seeded range noise)
        self.sonar = sonar or SonarModel()
        #: every contact (a robot touching a wall or another robot), oldest first
        self.contact_log: list[Contact] = []
        self._touching: set[tuple[str, str]] = set()
        self.lock = threading.RLock()
        self._cond = threading.Condition(self.lock)
        self.robots: dict[str, EmulatedRobot] = {}
        #: called (under the lock) after bytes from a client were applied; the runner's thread uses it
        self.on_receive: Optional[Callable[[], None]] = None

    @property
    def virtual(self) -> bool:
        return self.clock.is_virtual

    def now(self) -> float:
        """The world's clock (s)."""
        return self.clock.now()

    def add_robot(self, profile: RobotProfile | str, name: Optional[str] = None,
                  pose: tuple[float, float, float] = (0.0, 0.0, 0.0), noise: MotionNoise | None = None,
                  settings: FirmwareSettings | None = None, faults: FaultSpec | str | None = None) -> EmulatedRobot:
        """Add a robot of ``profile`` (a RobotProfile, a built-in name or a .p path) at ``pose`` (m, m, rad).

        ``name`` (default: the profile's subtype, numbered if taken) is the SYNC2 robot name and the key
        in :meth:`true_poses`. ``faults`` is a :class:`FaultSpec` or a spec string for its link.
        """
        prof = profile if isinstance(profile, RobotProfile) else load_profile(profile)
        if isinstance(faults, str):
            faults = FaultSpec.parse(faults)
        with self.lock:
            if name is None:
                name, k = prof.subtype, 2
                while name in self.robots:
                    name, k = f"{prof.subtype}-{k}", k + 1
            if name in self.robots:
                raise ValueError(f"the world already has a robot named {name!r}")
            if noise is not None and noise.seed == 0 and self.seed:
                seed = random.Random(f"aria-emu-noise:{self.seed}:{name}").getrandbits(32)
                noise = MotionNoise(noise.slip_std, noise.slip_bias, noise.encoder_std, seed=seed)
            robot = EmulatedRobot(self, name, prof, pose, noise, settings, faults, self.seed)
            self.robots[name] = robot
            if self.walls or len(self.robots) > 1:      # without anything to touch, the motion model runs free
                for r in self.robots.values():
                    r.body.collides = r._blocked
            return robot

    # ------------------------------------------------------------------ contacts
    @property
    def contacts(self) -> int:
        """How many times a robot touched a wall or another robot (a touch between two robots counts once)."""
        with self.lock:
            return len(self.contact_log)

    def _touch(self, robot: EmulatedRobot, other: Optional[EmulatedRobot]) -> None:
        """Called under the lock when ``robot``'s move is blocked by ``other`` (None: a wall). A new touch is
        logged and stops both robots (velocities zeroed; their stall bits are set while they touch)."""
        key = (robot.name, "wall") if other is None else tuple(sorted((robot.name, other.name)))
        robot.body.contact = True
        if other is not None:
            other.body.contact = True
        if key in self._touching:
            return
        self._touching.add(key)
        self.contact_log.append(Contact(self.clock.now(), robot.name, "wall" if other is None else other.name))
        for r in (robot, other):
            if r is not None:
                r.body.v = r.body.w = 0.0

    def _release_contacts(self) -> None:
        """Forget the touches of bodies that have moved apart; clear their contact flags."""
        for key in list(self._touching):
            a = self.robots[key[0]].body
            if key[1] == "wall" and "wall" not in self.robots:
                gap = self.walls.distance(a.x, a.y) - a.radius_m
                bodies = [a]
            else:
                b = self.robots[key[1]].body
                gap = math.hypot(a.x - b.x, a.y - b.y) - a.radius_m - b.radius_m
                bodies = [a, b]
            if gap > CONTACT_RELEASE_M:
                self._touching.discard(key)
                for body in bodies:
                    body.contact = False
        for key in self._touching:           # still touching something else
            for name in key:
                if name in self.robots:
                    self.robots[name].body.contact = True

    def __getitem__(self, name: str) -> EmulatedRobot:
        return self.robots[name]

    def true_poses(self) -> dict[str, tuple[float, float, float]]:
        """``{name: (x m, y m, th rad)}`` of every robot, world frame (the camera's truth callable)."""
        with self.lock:
            return {name: r.true_pose for name, r in self.robots.items()}

    # ------------------------------------------------------------------ time
    def next_due(self) -> float:
        """The earliest time (s) any robot or link needs stepping (inf if none)."""
        with self.lock:
            return min((r.next_due() for r in self.robots.values()), default=math.inf)

    def step_to(self, t: float) -> None:
        """Integrate every robot up to ``t`` (s)."""
        with self.lock:
            for r in self.robots.values():
                r.advance_to(t)
            if self._touching:
                self._release_contacts()

    def advance(self, dt: float) -> float:
        """Virtual clock only: move time forward by ``dt`` s, event by event; returns the new time."""
        if not self.virtual:
            raise RuntimeError("World.advance needs a VirtualClock; with real time the emulator's thread steps it")
        if dt < 0:
            raise ValueError(f"cannot advance by a negative time ({dt} s)")
        clock: VirtualClock = self.clock  # type: ignore[assignment]
        target = clock.now() + dt
        while True:
            with self.lock:
                now = clock.now()
                nxt = min(target, self.next_due())
            # the clock is advanced without the world's lock: it wakes client threads, which may hold their
            # own locks while writing to a robot (and so wait for the world's lock)
            if nxt > now:
                clock.advance(nxt - now)
            with self.lock:
                self.step_to(clock.now())
            if nxt >= target - TIME_EPS:
                return clock.now()

    # ------------------------------------------------------------------ waiting for clients
    def _received(self) -> None:
        self._cond.notify_all()
        if self.on_receive is not None:
            self.on_receive()

    def packet_counts(self) -> dict[str, int]:
        """``{name: valid packets received so far}``: a mark for :meth:`wait_packets`."""
        with self.lock:
            return {name: r.firmware.stats.packets for name, r in self.robots.items()}

    def wait_packets(self, targets: Mapping[str, int], timeout: float = 5.0) -> bool:
        """Block until each named robot has received at least ``targets[name]`` valid packets in total.

        ``timeout`` is wall-clock seconds (the client's bytes travel in real time even when the world's
        clock is virtual). Returns False on timeout.
        """
        return self.wait_until(
            lambda: all(self.robots[n].firmware.stats.packets >= k for n, k in targets.items()), timeout)

    def wait_until(self, condition: Callable[[], bool], timeout: float = 5.0) -> bool:
        """Block until ``condition()`` (evaluated under the lock after every packet received) holds.

        ``timeout`` in wall-clock seconds; returns False on timeout.
        """
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                if condition():
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, 0.5))


__all__ = ["Contact", "EmulatedRobot", "World"]
