"""Robot state from server records: the snapshot the application sees, and the tracker that builds it.

:class:`StateTracker` is pure (no threads, no I/O): the live client and the offline replay feed it the
same records with the same timestamps and get the same sequence of :class:`RobotState` snapshots.
"""
from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass, field

from ..profiles import RobotProfile
from ..protocol import SIP_MOVING, SIP_STOPPED, EncoderRecord, IoRecord, MotorSip, OdometryTracker, Packet

log = logging.getLogger(__name__)


class LinkState(enum.Enum):
    """Where the client's connection to the robot stands."""

    CONNECTING = "connecting"  #: handshake in progress (first connect)
    CONNECTED = "connected"  #: SIPs arriving; commands go out
    STALE = "stale"  #: still connected (commands go out) but no SIP for ``stale_timeout``: the state is old
    LOST = "lost"  #: link lost (silence or port failure); reconnecting if enabled
    CLOSED = "closed"  #: closed by the application (or gave up reconnecting)


@dataclass(frozen=True, slots=True)
class RobotState:
    """One snapshot of the robot, made when a SIP arrives. SI units throughout.

    ``pose`` is (x m, y m, theta rad) of the firmware's odometry, unwrapped: x and y do not jump when
    the 15-bit counters wrap and theta is continuous (it counts whole turns). ``t`` is the client
    clock's time (s) when the SIP's last byte was read; ``read_monotonic`` the same instant in
    ``time.monotonic()`` seconds (real time even on a virtual clock; None in a replay), where a
    runtime's SIP-to-command latency starts.
    """

    t: float
    pose: tuple[float, float, float]
    v: float  #: translational velocity (m/s)
    w: float  #: rotational velocity (rad/s, counter-clockwise positive)
    left_wheel: float  #: left wheel velocity (m/s)
    right_wheel: float  #: right wheel velocity (m/s)
    battery: float  #: battery voltage (V)
    stalled: bool  #: either motor stalled
    left_stalled: bool
    right_stalled: bool
    front_bumpers: int  #: front bumper segments 1..7 as bits 0..6
    rear_bumpers: int  #: rear bumper segments 1..7 as bits 0..6
    motors_enabled: bool
    sonar_enabled: bool
    estop: bool  #: the robot's e-stop is pressed (or unrelieved)
    moving: bool  #: the firmware says it is moving (SIP type 0x33)
    sonar: tuple[float | None, ...]  #: latest range (m) per sonar number, None until first read
    sonar_updated: tuple[int, ...]  #: sonar numbers read in this SIP
    digital_in: int | None  #: SIP digital-input byte (None if the firmware does not send it)
    digital_out: int | None
    analog: int | None  #: SIP analog reading of the selected port (0..255)
    io: IoRecord | None  #: the latest IO packet (IOREQUEST), if any
    encoders: tuple[int, int] | None  #: the latest (left, right) encoder counts (ENCODER), if any
    sip_count: int  #: SIPs received since the client was made (across reconnects)
    sip: MotorSip | None = field(default=None, compare=False, repr=False)  #: the raw record
    #: ``time.monotonic()`` (s) when the serial read that returned the SIP's last byte returned
    read_monotonic: float | None = field(default=None, compare=False, repr=False)

    @property
    def x(self) -> float:
        return self.pose[0]

    @property
    def y(self) -> float:
        return self.pose[1]

    @property
    def theta(self) -> float:
        """Continuous heading (rad)."""
        return self.pose[2]

    @property
    def heading(self) -> float:
        """Heading wrapped into (-pi, pi] (rad)."""
        th = self.pose[2]
        return th - 2 * math.pi * math.floor((th + math.pi) / (2 * math.pi))

    def as_dict(self) -> dict[str, object]:
        """JSON-ready view (sonar as a list with None for unread discs)."""
        return {
            "t": self.t, "pose": list(self.pose), "v": self.v, "w": self.w,
            "left_wheel": self.left_wheel, "right_wheel": self.right_wheel, "battery": self.battery,
            "stalled": self.stalled, "front_bumpers": self.front_bumpers, "rear_bumpers": self.rear_bumpers,
            "motors_enabled": self.motors_enabled, "sonar_enabled": self.sonar_enabled, "estop": self.estop,
            "moving": self.moving, "sonar": list(self.sonar), "digital_in": self.digital_in,
            "digital_out": self.digital_out, "analog": self.analog,
            "io": None if self.io is None else {
                "digital_in": list(self.io.digital_in), "digital_out": list(self.io.digital_out),
                "analog_v": list(self.io.analog_v)},
            "encoders": None if self.encoders is None else list(self.encoders),
            "sip_count": self.sip_count,
        }


class StateTracker:
    """Builds :class:`RobotState` snapshots from decoded records (not thread-safe; one owner).

    Odometry is unwrapped across the whole life of the tracker, reconnects included, so the pose stays
    continuous as long as the firmware kept its counters (it is not reset between connections).
    """

    def __init__(self, profile: RobotProfile) -> None:
        self.profile = profile
        self.odometry = OdometryTracker(profile)
        n = max(int(profile.sonar_num), len(profile.sonars))
        self._sonar: list[float | None] = [None] * n
        self._io: IoRecord | None = None
        self._encoders: tuple[int, int] | None = None
        self._warned_sonar: set[int] = set()
        self.sip_count = 0
        self.state: RobotState | None = None

    def update_sip(self, sip: MotorSip, t: float, read_monotonic: float | None = None) -> RobotState:
        """Take one SIP (decoded with this tracker's profile) received at ``t`` (s; ``read_monotonic`` the same
        instant in ``time.monotonic()`` seconds, if known); return the new state."""
        pose = self.odometry.update_sip(sip)
        updated = []
        unit = self.profile.range_unit_m
        for num, rng in sip.sonar:
            if 0 <= num < len(self._sonar):
                self._sonar[num] = rng * unit
                updated.append(num)
            elif num not in self._warned_sonar:
                self._warned_sonar.add(num)
                log.warning("SIP reports sonar %d, which profile %s does not have; ignoring it",
                            num, self.profile.subtype)
        self.sip_count += 1
        vu = self.profile.velocity_unit_mps
        state = RobotState(
            t=t, pose=pose, v=sip.v_mps, w=sip.w_radps,
            left_wheel=sip.left_vel_raw * vu, right_wheel=sip.right_vel_raw * vu,
            battery=sip.battery_v, stalled=sip.stalled, left_stalled=sip.left_stalled,
            right_stalled=sip.right_stalled, front_bumpers=sip.front_bumpers, rear_bumpers=sip.rear_bumpers,
            motors_enabled=sip.motors_enabled, sonar_enabled=sip.sonar_enabled, estop=sip.estop,
            moving=sip.moving, sonar=tuple(self._sonar), sonar_updated=tuple(updated),
            digital_in=sip.digital_in, digital_out=sip.digital_out, analog=sip.analog,
            io=self._io, encoders=self._encoders, sip_count=self.sip_count, sip=sip, read_monotonic=read_monotonic,
        )
        self.state = state
        return state

    def update_io(self, record: IoRecord) -> None:
        """Keep the latest IO packet; it appears in the next state."""
        self._io = record

    def update_encoder(self, record: EncoderRecord) -> None:
        """Keep the latest encoder counts; they appear in the next state."""
        self._encoders = (record.left, record.right)


def sip_ages(packets: list[Packet], cycle_s: float, t_read: float, last_t: float | None = None) -> list[float]:
    """How long (s) before their read at ``t_read`` each of one chunk's packets is taken to have arrived: a chunk
    holding n SIPs (a reader that ran late, a link that stalled and caught up) gives its last SIP the read's
    time and each earlier one ``cycle_s`` (the robot's SIP period) more, so that each SIP's odometry keeps its
    own time (stamped alike, every SIP but the first would be a sample no newer than the one before, and lost
    to an estimator). The stamps stay after ``last_t``, the previous SIP's: SIPs that came closer together
    than a cycle (the one before read late) are spread evenly between it and the read. The live client and
    the replay of its capture stamp alike through this."""
    sips = [i for i, p in enumerate(packets) if p.type in (SIP_STOPPED, SIP_MOVING)]
    ages = [0.0] * len(packets)
    n = len(sips)
    if n < 2:
        return ages
    back = [(n - 1 - k) * cycle_s for k in range(n)]
    if last_t is not None and t_read - back[0] <= last_t:
        span = t_read - last_t
        if span <= 0:
            return ages
        back = [span * (n - 1 - k) / n for k in range(n)]
    for i, age in zip(sips, back):
        ages[i] = age
    return ages
