"""The robot controller's firmware (ARCOS as a client sees it): connection state machine, commands,
server packets, watchdog.

Bytes from the client go through the codec's :class:`PacketParser` and :func:`decode_command`; every
decoded command is logged with its time (:attr:`Firmware.log`). The state machine is what a client counts on
(docs/protocol.md, section 5):

* **closed**: SYNC0, SYNC1, SYNC2 are answered in order (the SYNC2 reply carries the robot's name,
  type and subtype); anything unexpected resets the sync step; garbage between packets is skipped.
* **synchronised**: OPEN starts the SIP stream, one SIP every SIP cycle on the controller's own
  free-running cycle grid (so a SIP cycle of virtual time always holds exactly one SIP).
* **open**: 0 is PULSE, 2 is CLOSE (stop the stream, stop and disable the motors, back to closed);
  a client that reconnects without closing sees the standing SIP stream (0x32 stopped, 0x33 moving)
  and its SYNC0 reads as PULSE.

Watchdog: with no valid packet for the CONFIG watchdog time (2 s by default) while open, the
velocity setpoints go to zero (the robot brakes at its decelerations), SIPs keep flowing, and the
next command is obeyed normally.

Personalities (:attr:`FirmwareSettings.personality`): ``"arcos"`` (the default) is the robot's own
firmware as above. ``"amrisim"`` behaves as the AMRISim simulator (MobileSim's successor) does on
its TCP port: every SIP has type 0x32, moving or not; SYNC2 and CONFIG name the robot "AMRISim"
(serial number "SIM", firmware "S.0"); the motors are enabled from the start; the watchdog CONFIG
reports is not enforced; ENCODER requests are ignored; CLOSE (in any state: a command 2 with an
argument) closes the client's connection; and whenever a client disconnects the robot is reset
(:meth:`Firmware.reset`: back at its start pose, odometry zero, closed).

Motion commands (VEL, RVEL, VEL2, MOVE, HEAD, ...) are obeyed only while the motors are enabled;
otherwise they are logged and counted in ``stats.ignored_disabled``. Wire units: mm, mm/s, mm/s^2,
degrees, deg/s, deg/s^2; everything is converted to SI before it reaches the motion model.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Callable, Optional

from ..profiles.profile import EXACT_ANGLE_CONV, RobotProfile
from ..protocol import (
    BAUD_RATES, Command, CommandPacket, ConfigRecord, EncoderRecord, IoRecord, MotorSip, PacketParser,
    SipFlags, SyncReply, decode_command,
)
from .motion import DiffDrive
from .walls import SONAR_MAX_RANGE_M

#: Tolerance when comparing event times (s).
TIME_EPS = 1e-9


@dataclass
class FirmwareSettings:
    """Per-robot firmware settings beyond the profile (units in the names)."""

    #: robot name in the SYNC2 reply and CONFIG (None: the emulated robot's name)
    name: Optional[str] = None
    serial_number: str = "EMU0001"
    firmware_version: str = "aria_link-emu 1.0"
    battery_v: float = 12.5
    #: CONFIG ResetBaud: 2 invites the client to switch baud (HOSTBAUD); 0 (default) tells it not to
    reset_baud: int = 0
    #: baud index (0..4 for 9600..115200) the host port starts at and returns to after CLOSE
    host_baud_index: int = 0
    #: optional SIP tail groups sent (0..10); 5 = through the fault flags, as SH firmware does
    sip_tail_groups: int = 5
    #: motors enabled at power-on (ARCOS starts with them off)
    motors_enabled: bool = False
    sonar_enabled: bool = True
    sonar_cycle_ms: int = 40
    ticks_per_mm: int = 128
    #: overrides the profile's firmware watchdog (ms; 0 disables it)
    watchdog_ms: Optional[int] = None
    #: how many received commands the log keeps (oldest dropped first)
    log_limit: int = 1_000_000
    #: where in the SIP cycle this robot's SIPs fall, s after its power-on (0 <= phase < the cycle). Real robots
    #: are switched on at different times, so their SIP cycles are not in phase with each other.
    sip_phase_s: float = 0.0
    #: ``"arcos"`` (the robot's firmware) or ``"amrisim"`` (the simulator's habits; see the module docstring)
    personality: str = "arcos"


#: What :attr:`FirmwareSettings.personality` may be.
PERSONALITIES = ("arcos", "amrisim")
#: What the simulator says about itself in SYNC2 and CONFIG (name, serial number, firmware version).
SIMULATOR_IDENTITY = ("AMRISim", "SIM", "S.0")

SIP_PHASES = ("spread", "aligned")


def sip_phases(count: int, cycle_s: float, how: str = "spread") -> list[float]:
    """:attr:`FirmwareSettings.sip_phase_s` for ``count`` robots: ``spread`` evenly over the cycle (s), as robots
    switched on at different times are, or ``aligned`` (all 0: every robot's SIP at the same instant)."""
    if how not in SIP_PHASES:
        raise ValueError(f"SIP phases must be one of {', '.join(SIP_PHASES)}, got {how!r}")
    return [i * cycle_s / count if how == "spread" else 0.0 for i in range(count)]


@dataclass(frozen=True, slots=True)
class ReceivedCommand:
    """One decoded command as the robot received it: time (s), number, argument, state it arrived in."""

    t_s: float
    number: int
    name: str
    arg: Optional[int]
    data: Optional[bytes]
    state: str
    #: the number of valid packets received up to and including this one (compare with a mark)
    seq: int = 0

    @property
    def frame(self) -> tuple[int, Optional[int], Optional[bytes]]:
        """(number, arg, data): what identifies the command independently of its time."""
        return (self.number, self.arg, self.data)


@dataclass
class FirmwareStats:
    """Counters kept by the firmware (since power-on)."""

    bytes_in: int = 0
    packets: int = 0
    malformed: int = 0
    unknown: int = 0
    ignored: int = 0
    ignored_disabled: int = 0
    ignored_closed: int = 0
    sync_resets: int = 0
    opens: int = 0
    closes: int = 0
    watchdog_trips: int = 0
    hang_ups: int = 0  #: client connections the robot closed (the simulator, after CLOSE)
    resets: int = 0  #: resets after a client disconnected (the simulator)
    sips: int = 0
    configs: int = 0
    packets_out: int = 0
    bytes_out: int = 0


CLOSED = "closed"
OPEN = "open"


class Firmware:
    """The firmware of one robot, driving a :class:`DiffDrive`.

    ``send(frame)`` is called with every packet the robot emits. Time is passed in by the caller
    (:meth:`receive` and :meth:`on_time`, seconds of the world's clock); :meth:`next_due` tells the
    caller when the firmware next needs :meth:`on_time`. ``hang_up()`` is called when the robot ends
    the client's connection (the simulator personality, after CLOSE).
    """

    def __init__(self, profile: RobotProfile, body: DiffDrive, name: str, send: Callable[[bytes], None],
                 settings: FirmwareSettings | None = None,
                 sonar: Callable[[float, float, float], float] | None = None,
                 power_on_s: float = 0.0, hang_up: Callable[[], None] | None = None) -> None:
        self.profile = profile
        self.body = body
        self.settings = settings or FirmwareSettings()
        if self.settings.personality not in PERSONALITIES:
            raise ValueError(f"firmware personality must be one of {', '.join(PERSONALITIES)}, "
                             f"got {self.settings.personality!r}")
        #: True for the simulator personality (``"amrisim"``)
        self.simulator = self.settings.personality == "amrisim"
        self.robot_name = SIMULATOR_IDENTITY[0] if self.simulator else (self.settings.name or name)
        self._hang_up_client = hang_up
        self._hung_up = False
        #: ``sonar(x, y, th) -> range m`` of a transducer at a world pose (the world's echoes); None: no echoes
        self.sonar = sonar
        self._send_raw = send
        self.parser = PacketParser()
        self.stats = FirmwareStats()
        self.log: deque[ReceivedCommand] = deque(maxlen=self.settings.log_limit)
        self.cycle_s = profile.sip_cycle_s
        self.watchdog_s = (self.settings.watchdog_ms if self.settings.watchdog_ms is not None
                           else profile.firmware_watchdog_ms) / 1000.0
        #: the watchdog runs (the simulator reports one in CONFIG but does not enforce it)
        self.watchdog_enforced = self.watchdog_s > 0 and not self.simulator
        self.power_on_s = power_on_s
        phase = self.settings.sip_phase_s
        if not 0.0 <= phase < self.cycle_s:
            raise ValueError(f"sip_phase_s must be in [0, {self.cycle_s:g}) s (the SIP cycle), got {phase!r}")
        self._sip_origin_s = power_on_s + phase
        n = profile.sonar_num
        self._banks = [list(range(b, min(b + 8, n))) for b in range(0, n, 8)]
        self._power_on(power_on_s)

    def _power_on(self, now: float) -> None:
        """The state at power-on (or after a reset), at ``now`` (s); the SIP grid keeps its phase."""
        self.state = CLOSED
        self.sync_step = 0
        self._next_sip_k = 0
        self.next_sip_s = math.inf
        self.last_rx_s = now
        self.watchdog_tripped = False
        self.host_baud_index = self.settings.host_baud_index
        self.encoder_stream = False
        self.io_mode = 0  # 0 off, 1 once, 2 continuous
        self.sonar_enabled = self.settings.sonar_enabled
        self.bump_stall = 0
        self.digital_in = 0
        self.digital_out = 0
        self.body.enabled = self.settings.motors_enabled or self.simulator
        self._bank_pos = [0] * len(self._banks)
        self._sonar_credit = 0.0
        self._last_sonar_s = now

    def reset(self, pose: tuple[float, float, float], now: float) -> None:
        """Reset the robot as the simulator does when its client disconnects: the body back at ``pose``
        (x m, y m, th rad; the start pose) with its odometry at zero, then the power-on state at ``now``
        (s). The command log and the counters are kept."""
        self.stats.resets += 1
        self.body.reset(pose)
        self.parser.reset()
        self._power_on(now)

    # ------------------------------------------------------------------ input
    def receive(self, data: bytes, now: float) -> None:
        """Bytes from the client (any chunking), arriving at ``now`` (s)."""
        self.stats.bytes_in += len(data)
        self._hung_up = False
        for packet in self.parser.feed(data, now):
            if self._hung_up:
                return  # the connection those bytes came on is gone
            self.stats.packets += 1
            try:
                cmd = decode_command(packet)
            except ValueError:
                self.stats.malformed += 1
                continue
            self.last_rx_s = now
            self.watchdog_tripped = False
            self.log.append(ReceivedCommand(now, cmd.number, self._name(cmd), cmd.arg, cmd.data, self.state,
                                            self.stats.packets))
            if self.state == OPEN:
                self._open_command(cmd, now)
            else:
                self._closed_command(cmd, now)

    def _name(self, cmd: CommandPacket) -> str:
        """The command's name as this state reads it (0/1/2 are SYNC0/1/2 while closed, 1 then OPEN)."""
        if self.state == CLOSED and cmd.number in (0, 1, 2) and not (cmd.number == 1 and self.sync_step == 3):
            return f"SYNC{cmd.number}"
        return cmd.name

    def _closed_command(self, cmd: CommandPacket, now: float) -> None:
        n, step = cmd.number, self.sync_step
        if n == 0:
            self._send(SyncReply(0).encode())
            self.sync_step = 1
        elif n == 1 and step == 1:
            self._send(SyncReply(1).encode())
            self.sync_step = 2
        elif n == 2 and step == 2:
            self._send(SyncReply(2, self.robot_name, self.profile.robot_class, self.profile.subtype).encode())
            self.sync_step = 3
        elif n == 1 and step == 3:
            self._open(now)
        elif n == 2 and cmd.arg is not None and self.simulator:
            self._hang_up()  # CLOSE (SYNC2 has no argument): the simulator ends the connection
        else:
            self.stats.ignored_closed += 1
            if step:
                self.stats.sync_resets += 1
            self.sync_step = 0

    def _open(self, now: float) -> None:
        self.state = OPEN
        self.sync_step = 0
        self.stats.opens += 1
        k = math.floor((now - self._sip_origin_s) / self.cycle_s + TIME_EPS) + 1
        self._next_sip_k = k
        self.next_sip_s = self._sip_origin_s + k * self.cycle_s
        self._last_sonar_s = now
        self._sonar_credit = 0.0

    def close(self) -> None:
        """CLOSE: stop streaming, stop and disable the motors, back to the closed state."""
        self.state = CLOSED
        self.sync_step = 0
        self.stats.closes += 1
        self.next_sip_s = math.inf
        self.body.stop()
        self.body.enable(False)
        self.encoder_stream = False
        self.io_mode = 0
        self.host_baud_index = self.settings.host_baud_index

    def _open_command(self, cmd: CommandPacket, now: float) -> None:
        C = Command
        c, arg = cmd.command, cmd.arg
        body, lim = self.body, self.body.limits
        if c is None:
            self.stats.unknown += 1
            return
        if c in (C.PULSE, C.OPEN):
            return
        if c == C.CLOSE:
            self.close()
            if self.simulator:
                self._hang_up()
            return
        if c in _MOTION and not body.enabled:
            self.stats.ignored_disabled += 1
            return
        if c in _NEEDS_ARG and arg is None:
            self.stats.malformed += 1
            return
        r = math.radians
        if c == C.ENABLE:
            body.enable(arg != 0)
        elif c == C.VEL:
            body.set_velocity(arg / 1000.0)
        elif c in (C.RVEL, C.ROTATE):
            body.set_rot_velocity(r(arg))
        elif c == C.VEL2:
            left, right = cmd.wheels()
            div = self.profile.vel2_divisor
            body.set_wheels(left * div / 1000.0, right * div / 1000.0)
        elif c == C.MOVE:
            body.move(arg / 1000.0)
        elif c == C.HEAD:
            body.set_heading(r(arg))
        elif c == C.DHEAD:
            body.turn(r(arg))
        elif c == C.DCHEAD:
            body.shift_heading_setpoint(r(arg))
        elif c == C.STOP:
            body.stop()
        elif c == C.ESTOP:
            body.emergency_stop()
        elif c == C.SETV:
            lim.trans_vel_max_mps = min(abs(arg) / 1000.0, lim.trans_vel_top_mps)
        elif c == C.SETRV:
            lim.rot_vel_max_radps = min(r(abs(arg)), lim.rot_vel_top_radps)
            lim.rot_vel_max_pos_radps = lim.rot_vel_max_neg_radps = None
        elif c == C.SETRVDIR:
            if arg > 0:
                lim.rot_vel_max_pos_radps = min(r(arg), lim.rot_vel_top_radps)
            elif arg < 0:
                lim.rot_vel_max_neg_radps = min(r(-arg), lim.rot_vel_top_radps)
        elif c == C.SETA:
            if arg > 0:
                lim.trans_accel_mps2 = min(arg / 1000.0, lim.trans_accel_top_mps2)
            elif arg < 0:
                lim.trans_decel_mps2 = min(-arg / 1000.0, lim.trans_accel_top_mps2)
        elif c == C.SETRA:
            if arg > 0:
                lim.rot_accel_radps2 = min(r(arg), lim.rot_accel_top_radps2)
            elif arg < 0:
                lim.rot_decel_radps2 = min(r(-arg), lim.rot_accel_top_radps2)
        elif c == C.SETO:
            body.reset_odometry()
        elif c == C.CONFIG:
            self._send(self.config_record().encode())
            self.stats.configs += 1
        elif c == C.ENCODER and not self.simulator:
            self.encoder_stream = arg > 0
        elif c == C.IOREQUEST:
            self.io_mode = arg if arg in (0, 1, 2) else 2
        elif c == C.SONAR:
            self.sonar_enabled = arg != 0
        elif c == C.BUMPSTALL:
            self.bump_stall = arg & 3
        elif c == C.DIGOUT:
            mask, value = (arg >> 8) & 0xFF, arg & 0xFF
            self.digital_out = (self.digital_out & ~mask) | (value & mask)
        elif c == C.HOSTBAUD:
            if 0 <= arg < len(BAUD_RATES):
                self.host_baud_index = arg
        else:
            # BATTERYINFO (never "exit"), SAY, JOYINFO, GRIPPER, TTY2, SOUNDTOG, power switches, ...
            self.stats.ignored += 1

    # ------------------------------------------------------------------ time
    def next_due(self) -> float:
        """When :meth:`on_time` must next run (s): the next SIP, or the watchdog expiry (inf if none)."""
        due = self.next_sip_s
        if self.state == OPEN and self.watchdog_enforced and not self.watchdog_tripped:
            due = min(due, self.last_rx_s + self.watchdog_s)
        return due

    def on_time(self, now: float) -> None:
        """Run what is due at ``now`` (s): the watchdog, then the SIP (and ENCODER/IO packets)."""
        if self.state != OPEN:
            return
        if (self.watchdog_enforced and not self.watchdog_tripped
                and now + TIME_EPS >= self.last_rx_s + self.watchdog_s):
            self.watchdog_tripped = True
            self.stats.watchdog_trips += 1
            self.body.stop()
        if now + TIME_EPS >= self.next_sip_s:
            self._send(self.motor_sip(now).encode())
            self.stats.sips += 1
            if self.encoder_stream:
                self._send(self.encoder_record().encode())
            if self.io_mode:
                self._send(self.io_record().encode())
                if self.io_mode == 1:
                    self.io_mode = 0
            self._next_sip_k += 1
            self.next_sip_s = self._sip_origin_s + self._next_sip_k * self.cycle_s

    # ------------------------------------------------------------------ output
    def _hang_up(self) -> None:
        self.stats.hang_ups += 1
        self._hung_up = True
        if self._hang_up_client is not None:
            self._hang_up_client()

    def _send(self, frame: bytes) -> None:
        self.stats.packets_out += 1
        self.stats.bytes_out += len(frame)
        self._send_raw(frame)

    def motor_sip(self, now: float) -> MotorSip:
        """The SIP describing the robot at ``now`` (s), in wire units."""
        p, b, s = self.profile, self.body, self.settings
        pos_unit, vel_unit = p.position_unit_m, p.velocity_unit_mps
        stalled = b.stalled or b.contact
        stall = 0x0101 if stalled else 0
        if b.stalled and b.v > 0 and p.front_bumpers:
            stall |= ((1 << p.num_front_bumpers) - 1) << 9
        elif b.stalled and b.v < 0 and p.rear_bumpers:
            stall |= ((1 << p.num_rear_bumpers) - 1) << 1
        flags = SipFlags.MOTORS_ENABLED if b.enabled else 0
        if self.sonar_enabled and self._banks:
            for i in range(min(4, len(self._banks))):
                flags |= SipFlags.SONAR_ARRAY_1 << i
        battery = int(round(s.battery_v * 10))
        rotvel = math.degrees((b.right_mps - b.left_mps) / b.track_m) * 10.0
        sip = MotorSip(
            moving=b.moving and not self.simulator,
            x_raw=int(round(b.ox / pos_unit)) & 0x7FFF,
            y_raw=int(round(b.oy / pos_unit)) & 0x7FFF,
            th_raw=int(round(b.oth / EXACT_ANGLE_CONV)) % 4096,
            left_vel_raw=_s16(round(b.left_mps / vel_unit)),
            right_vel_raw=_s16(round(b.right_mps / vel_unit)),
            battery_raw=max(0, min(255, battery)),
            stall_bumpers=stall,
            control_raw=int(round(b.heading_setpoint / EXACT_ANGLE_CONV)) % 4096,
            flags=int(flags),
            compass_raw=0,
            sonar=self._sonar_readings(now),
        )
        tail = (0, 0, self.digital_in & 0xFF, self.digital_out & 0xFF, battery, 0, _s16(round(rotvel)), 0,
                0, -128, 0, int(round(now * 1e6)) & 0xFFFFFFFF, 0)
        names = ("gripper_port", "analog", "digital_in", "digital_out", "battery_x10", "charge_state",
                 "rotvel_x10", "fault_flags", "lat_vel", "temperature", "state_of_charge",
                 "controller_time_us", "flags3")
        group_sizes = (4, 1, 1, 1, 1, 1, 1, 1, 1, 1)
        count = sum(group_sizes[:max(0, min(10, s.sip_tail_groups))])
        for name, value in zip(names[:count], tail[:count]):
            setattr(sip, name, value)
        return sip

    def _sonar_readings(self, now: float) -> tuple[tuple[int, int], ...]:
        if not (self.sonar_enabled and self._banks):
            self._last_sonar_s = now
            return ()
        self._sonar_credit += (now - self._last_sonar_s) / (self.settings.sonar_cycle_ms / 1000.0)
        self._last_sonar_s = now
        fires = int(self._sonar_credit + TIME_EPS)
        self._sonar_credit -= fires
        fires = min(fires, 8)
        out = []
        unit = self.profile.range_unit_m
        b = self.body
        cos_t, sin_t = math.cos(b.th), math.sin(b.th)
        for _ in range(fires):
            for bank_i, bank in enumerate(self._banks):
                num = bank[self._bank_pos[bank_i]]
                self._bank_pos[bank_i] = (self._bank_pos[bank_i] + 1) % len(bank)
                pose = self.profile.sonars[num] if num < len(self.profile.sonars) else None
                rng_m = SONAR_MAX_RANGE_M
                if pose is not None and self.sonar is not None:
                    sx = b.x + cos_t * pose.x - sin_t * pose.y
                    sy = b.y + sin_t * pose.x + cos_t * pose.y
                    rng_m = self.sonar(sx, sy, b.th + pose.th)
                out.append((num, min(65535, int(round(rng_m / unit)))))
        return tuple(out)

    def config_record(self) -> "ConfigRecord":
        """The CONFIG packet: the profile's firmware tops and the current working limits."""
        p, lim, s = self.profile, self.body.limits, self.settings
        d = math.degrees
        serial, version = SIMULATOR_IDENTITY[1:] if self.simulator else (s.serial_number, s.firmware_version)
        return ConfigRecord(
            robot_type=p.robot_class, subtype=p.subtype, serial_number=serial, reserved=0,
            rot_vel_top=int(round(d(lim.rot_vel_top_radps))), trans_vel_top=int(round(lim.trans_vel_top_mps * 1000)),
            rot_accel_top=int(round(d(lim.rot_accel_top_radps2))),
            trans_accel_top=int(round(lim.trans_accel_top_mps2 * 1000)), pwm_max=1000, name=self.robot_name,
            sip_cycle_ms=int(round(self.cycle_s * 1000)), host_baud=self.host_baud_index, aux1_baud=0,
            has_gripper=0, front_sonar=1 if p.sonar_num > 0 else 0, rear_sonar=1 if p.sonar_num > 8 else 0,
            low_battery_x10=110, rev_count=16570, watchdog_ms=int(round(self.watchdog_s * 1000)), normal_mpacs=1,
            stall_val=200, stall_count=200, joy_vel=300, joy_rot_vel=50,
            rot_vel_max=int(round(d(lim.rot_vel_max_radps))), trans_vel_max=int(round(lim.trans_vel_max_mps * 1000)),
            rot_accel=int(round(d(lim.rot_accel_radps2))), rot_decel=int(round(d(lim.rot_decel_radps2))),
            rot_kp=40, rot_kv=20, rot_ki=0,
            trans_accel=int(round(lim.trans_accel_mps2 * 1000)), trans_decel=int(round(lim.trans_decel_mps2 * 1000)),
            trans_kp=40, trans_kv=20, trans_ki=0,
            front_bumps=p.num_front_bumpers if p.front_bumpers else 0,
            rear_bumps=p.num_rear_bumpers if p.rear_bumpers else 0, has_charger=0,
            sonar_cycle_ms=s.sonar_cycle_ms, reset_baud=s.reset_baud, gyro_type=0, drift_factor=0,
            aux2_baud=0, aux3_baud=0, ticks_mm=s.ticks_per_mm, shutdown_voltage_x10=105,
            firmware_version=version, gyro_cw=0, gyro_ccw=0, kinematics_delay_ms=0,
            lat_vel_top=0, lat_accel_top=0, lat_vel_max=0, lat_accel=0, lat_decel=0,
            powerbot_charge_threshold=0,
        )

    def encoder_record(self) -> EncoderRecord:
        """Encoder counts (ticks since power-on, signed 32-bit wrap)."""
        k = self.settings.ticks_per_mm * 1000.0
        return EncoderRecord(_s32(round(self.body.enc_left_m * k)), _s32(round(self.body.enc_right_m * k)))

    def io_record(self) -> IoRecord:
        return IoRecord(bytes((self.digital_in & 0xFF,)), bytes((self.digital_out & 0xFF,)), (0,) * 5)

    @property
    def baud(self) -> int:
        """The host-port rate the firmware believes it runs at (baud)."""
        return BAUD_RATES[self.host_baud_index]


def _s16(v: float) -> int:
    return max(-32768, min(32767, int(v)))


def _s32(v: int) -> int:
    v &= 0xFFFFFFFF
    return v - (1 << 32) if v & 0x80000000 else v


_MOTION = frozenset({
    Command.VEL, Command.RVEL, Command.ROTATE, Command.VEL2, Command.MOVE, Command.HEAD, Command.DHEAD,
    Command.DCHEAD,
})
_NEEDS_ARG = frozenset({
    Command.ENABLE, Command.VEL, Command.RVEL, Command.ROTATE, Command.VEL2, Command.MOVE, Command.HEAD,
    Command.DHEAD, Command.DCHEAD, Command.SETV, Command.SETRV, Command.SETRVDIR, Command.SETA, Command.SETRA,
    Command.ENCODER, Command.IOREQUEST, Command.SONAR, Command.BUMPSTALL, Command.DIGOUT, Command.HOSTBAUD,
})

__all__ = ["CLOSED", "OPEN", "PERSONALITIES", "SIMULATOR_IDENTITY", "Firmware", "FirmwareSettings", "FirmwareStats",
           "ReceivedCommand"]
