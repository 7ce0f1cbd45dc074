"""Server packets other than the motor SIP: CONFIG (0x20), ENCODER (0x90), IO (0xF0), SYNC replies,
and :func:`decode`, which turns any server packet into its typed record.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field, fields, make_dataclass

from ..profiles.profile import RobotProfile
from .framing import Packet, encode_packet
from .sip import SIP_MOVING, SIP_STOPPED, MalformedPacket, MotorSip, decode_sip

CONFIG_TYPE = 0x20
ENCODER_TYPE = 0x90
IO_TYPE = 0xF0
SYNC_TYPES = (0x00, 0x01, 0x02)
RESET_TYPES = (0xFE, 0xFF)  # microcontroller reset notifications

# ----------------------------------------------------------------------------------------------
# CONFIG
# ----------------------------------------------------------------------------------------------

#: CONFIG fields in wire order: (attribute, kind) where kind is "s" (NUL-terminated string) or a
#: struct code (B u8, b s8, H u16, h s16, I u32). Units: mm/s, mm/s^2, deg/s, deg/s^2, ms, V x 10.
CONFIG_FIELDS: tuple[tuple[str, str], ...] = (
    ("robot_type", "s"), ("subtype", "s"), ("serial_number", "s"), ("reserved", "B"),
    ("rot_vel_top", "H"), ("trans_vel_top", "H"), ("rot_accel_top", "H"), ("trans_accel_top", "H"),
    ("pwm_max", "H"), ("name", "s"), ("sip_cycle_ms", "B"), ("host_baud", "B"), ("aux1_baud", "B"),
    ("has_gripper", "H"), ("front_sonar", "H"), ("rear_sonar", "B"), ("low_battery_x10", "H"),
    ("rev_count", "H"), ("watchdog_ms", "H"), ("normal_mpacs", "B"), ("stall_val", "H"),
    ("stall_count", "H"), ("joy_vel", "H"), ("joy_rot_vel", "H"), ("rot_vel_max", "H"),
    ("trans_vel_max", "H"), ("rot_accel", "H"), ("rot_decel", "H"), ("rot_kp", "H"), ("rot_kv", "H"),
    ("rot_ki", "H"), ("trans_accel", "H"), ("trans_decel", "H"), ("trans_kp", "H"), ("trans_kv", "H"),
    ("trans_ki", "H"), ("front_bumps", "B"), ("rear_bumps", "B"), ("has_charger", "B"),
    ("sonar_cycle_ms", "B"), ("reset_baud", "B"), ("gyro_type", "B"), ("drift_factor", "h"),
    ("aux2_baud", "B"), ("aux3_baud", "B"), ("ticks_mm", "H"), ("shutdown_voltage_x10", "H"),
    ("firmware_version", "s"), ("gyro_cw", "H"), ("gyro_ccw", "H"), ("kinematics_delay_ms", "B"),
    ("lat_vel_top", "H"), ("lat_accel_top", "H"), ("lat_vel_max", "H"), ("lat_accel", "H"),
    ("lat_decel", "H"), ("powerbot_charge_threshold", "H"), ("pdb_port", "B"),
    ("gyro_rate_limit", "H"), ("high_temperature_shutdown", "b"), ("power_bits", "H"),
    ("battery_type", "B"), ("state_of_charge_low", "H"), ("state_of_charge_shutdown", "H"),
    ("firmware_bootloader_version", "s"), ("config_flags", "I"), ("gyro_fw_version", "h"),
)
_CONFIG_STRUCTS = {code: struct.Struct("<" + code) for _, code in CONFIG_FIELDS if code != "s"}


class _ConfigSI:
    """SI views of a CONFIG record."""

    @property
    def trans_vel_max_mps(self) -> float:
        return (self.trans_vel_max or 0) / 1000.0

    @property
    def trans_vel_top_mps(self) -> float:
        return (self.trans_vel_top or 0) / 1000.0

    @property
    def rot_vel_max_radps(self) -> float:
        return math.radians(self.rot_vel_max or 0)

    @property
    def rot_vel_top_radps(self) -> float:
        return math.radians(self.rot_vel_top or 0)

    @property
    def trans_accel_mps2(self) -> float:
        return (self.trans_accel or 0) / 1000.0

    @property
    def trans_decel_mps2(self) -> float:
        return (self.trans_decel or 0) / 1000.0

    @property
    def rot_accel_radps2(self) -> float:
        return math.radians(self.rot_accel or 0)

    @property
    def rot_decel_radps2(self) -> float:
        return math.radians(self.rot_decel or 0)

    @property
    def watchdog_s(self) -> float:
        return (self.watchdog_ms or 0) / 1000.0

    @property
    def sip_cycle_s(self) -> float:
        return (self.sip_cycle_ms or 0) / 1000.0

    @property
    def low_battery_v(self) -> float:
        return (self.low_battery_x10 or 0) / 10.0

    def as_dict(self) -> dict[str, object]:
        """The fields the firmware sent (absent ones left out), by attribute name."""
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}

    def payload(self) -> bytes:
        """Payload bytes of the fields present, in wire order, up to the first absent one."""
        out = bytearray()
        for name, code in CONFIG_FIELDS:
            value = getattr(self, name)
            if value is None:
                break
            if code == "s":
                out += value.encode("latin-1") + b"\x00"
            else:
                out += _CONFIG_STRUCTS[code].pack(value)
        return bytes(out)

    def encode(self) -> bytes:
        return encode_packet(CONFIG_TYPE, self.payload())


ConfigRecord = make_dataclass(
    "ConfigRecord",
    [(name, "str | None" if code == "s" else "int | None", field(default=None)) for name, code in CONFIG_FIELDS],
    bases=(_ConfigSI,),
    namespace={"__doc__": "The CONFIG packet (0x20): firmware settings, fields in wire order "
                          "(see CONFIG_FIELDS); absent trailing fields are None. Raw units: mm/s, "
                          "deg/s, mm/s^2, deg/s^2, ms, V x 10; *_mps/*_radps/*_s properties give SI."},
)
ConfigRecord.__module__ = __name__


def decode_config(p: bytes) -> "ConfigRecord":
    """Decode a CONFIG payload; fields past the end of a shorter firmware's packet stay None."""
    values: dict[str, object] = {}
    pos, size = 0, len(p)
    for name, code in CONFIG_FIELDS:
        if pos >= size:
            break
        if code == "s":
            end = p.find(b"\x00", pos)
            if end < 0:
                raise MalformedPacket(f"CONFIG string field {name} has no terminating NUL")
            values[name] = p[pos:end].decode("latin-1")
            pos = end + 1
        else:
            st = _CONFIG_STRUCTS[code]
            if pos + st.size > size:
                break
            values[name] = st.unpack_from(p, pos)[0]
            pos += st.size
    return ConfigRecord(**values)


# ----------------------------------------------------------------------------------------------
# ENCODER, IO, SYNC
# ----------------------------------------------------------------------------------------------

_ENCODER = struct.Struct("<ii")
#: Volts per analog count in IO packets (5 V over 1024 counts).
ANALOG_VOLTS_PER_COUNT = 0.0048828


@dataclass(frozen=True, slots=True)
class EncoderRecord:
    """ENCODER packet (0x90): raw left and right encoder counts (signed 32-bit)."""

    left: int
    right: int

    def encode(self) -> bytes:
        return encode_packet(ENCODER_TYPE, _ENCODER.pack(self.left, self.right))


@dataclass(frozen=True, slots=True)
class IoRecord:
    """IO packet (0xF0): digital input and output bytes and analog readings (10-bit counts)."""

    digital_in: bytes = b""
    digital_out: bytes = b""
    analog: tuple[int, ...] = ()

    @property
    def analog_v(self) -> tuple[float, ...]:
        """Analog readings in volts."""
        return tuple((a & 0xFFF) * ANALOG_VOLTS_PER_COUNT for a in self.analog)

    def encode(self) -> bytes:
        body = bytearray((len(self.digital_in),)) + self.digital_in
        body += bytes((len(self.digital_out),)) + self.digital_out
        body += bytes((len(self.analog),)) + struct.pack("<%dH" % len(self.analog), *self.analog)
        return encode_packet(IO_TYPE, bytes(body))


@dataclass(frozen=True, slots=True)
class SyncReply:
    """Reply to SYNC0/1/2 (types 0..2); SYNC2's carries the robot's name, type and subtype."""

    step: int
    name: str = ""
    robot_type: str = ""
    subtype: str = ""

    def encode(self) -> bytes:
        if self.step != 2:
            return encode_packet(self.step)
        text = b"".join(s.encode("latin-1") + b"\x00" for s in (self.name, self.robot_type, self.subtype))
        return encode_packet(2, text)


def _decode_io(p: bytes) -> IoRecord:
    try:
        pos = 0
        n_in = p[pos]
        din = p[pos + 1:pos + 1 + n_in]
        pos += 1 + n_in
        n_out = p[pos]
        dout = p[pos + 1:pos + 1 + n_out]
        pos += 1 + n_out
        n_an = p[pos]
        analog = struct.unpack_from("<%dH" % n_an, p, pos + 1)
    except (IndexError, struct.error):
        raise MalformedPacket(f"IO packet of {len(p)} bytes is shorter than its counts say") from None
    if len(din) != n_in or len(dout) != n_out:
        raise MalformedPacket(f"IO packet of {len(p)} bytes is shorter than its counts say")
    return IoRecord(bytes(din), bytes(dout), analog)


def _decode_sync(type_: int, p: bytes) -> SyncReply:
    if type_ != 2:
        return SyncReply(type_)
    parts = p.split(b"\x00")
    if len(parts) < 3:
        raise MalformedPacket("SYNC2 reply lacks the name, type and subtype strings")
    name, robot_type, subtype = (s.decode("latin-1") for s in parts[:3])
    return SyncReply(2, name, robot_type, subtype)


ServerRecord = MotorSip | ConfigRecord | EncoderRecord | IoRecord | SyncReply | Packet


def decode(packet: Packet, profile: RobotProfile | None = None) -> ServerRecord:
    """Turn a server packet into its typed record; unknown types come back as the plain Packet.

    ``profile`` gives the SIP its SI conversions. Raises MalformedPacket for a known type whose
    payload does not fit its layout.
    """
    t = packet.type
    if t == SIP_STOPPED or t == SIP_MOVING:
        return decode_sip(t, packet.payload, profile)
    if t == CONFIG_TYPE:
        return decode_config(packet.payload)
    if t == ENCODER_TYPE:
        if len(packet.payload) < 8:
            raise MalformedPacket(f"ENCODER payload of {len(packet.payload)} bytes is shorter than 8")
        return EncoderRecord(*_ENCODER.unpack_from(packet.payload, 0))
    if t == IO_TYPE:
        return _decode_io(packet.payload)
    if t in SYNC_TYPES:
        return _decode_sync(t, packet.payload)
    return packet
