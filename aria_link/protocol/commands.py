"""The ARCOS command table and client-command encoding/decoding.

A client packet's type byte is the command number. An optional argument follows, introduced by an
argument-type byte: ``0x3B`` (non-negative integer), ``0x1B`` (negative integer, magnitude sent) or
``0x2B`` (string or data). Integers are sent as 16-bit little-endian magnitudes: the sign lives only in
the type byte. VEL2 packs two signed wheel bytes (left high, right low) into one signed 16-bit value
before that sign/magnitude split.

Physical units at this layer are the wire's: mm, mm/s, mm/s^2, degrees, deg/s, deg/s^2.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass

from .framing import PROTOCOL_PAYLOAD_LIMIT, Packet, encode_packet

INTARG = 0x3B
NINTARG = 0x1B
STRARG = 0x2B

#: Longest string for a length-prefixed string argument (ARIA's comStr/comStrN limit).
MAX_STRING = 199


class ArgKind(enum.Enum):
    """The shape of a command's argument."""

    NONE = "none"  #: no argument
    INT = "int"  #: a signed integer (sign-and-magnitude on the wire), required
    OPT_INT = "optional int"  #: no argument or an integer (OPEN/CLOSE as ARIA sends them, ESTOP, ...)
    VEL2 = "two signed bytes"  #: (left, right) wheel units, each -128..127
    STR = "string"  #: length-prefixed string or bytes, at most 199
    DATA = "data"  #: raw bytes with no length byte, at most 200


class Command(enum.IntEnum):
    """Every ARCOS command number (aliases share the number of the first name)."""

    PULSE = 0
    OPEN = 1
    CLOSE = 2
    POLLING = 3
    ENABLE = 4
    SETA = 5
    SETV = 6
    SETO = 7
    MOVE = 8
    ROTATE = 9
    SETRV = 10
    VEL = 11
    HEAD = 12
    DHEAD = 13
    SAY = 15
    JOYINFO = 17
    CONFIG = 18
    ENCODER = 19
    SETRVDIR = 20
    RVEL = 21
    DCHEAD = 22
    SETRA = 23
    IMUREQUEST = 26
    SONAR = 28
    STOP = 29
    DIGOUT = 30
    VEL2 = 32
    GRIPPER = 33
    ADSEL = 35
    GRIPPERVAL = 36
    GRIPPERPACREQUEST = 37
    IOREQUEST = 40
    PTUPOS = 41
    TTY2 = 42
    GETAUX = 43
    BUMPSTALL = 44
    TCM2 = 45
    JOYDRIVE = 47
    MOVINGBLINK = 49
    HOSTBAUD = 50
    AUX1BAUD = 51
    AUX2BAUD = 52
    ESTOP = 55
    ESTALL = 56
    GYRO = 58
    TTY4 = 60
    GETAUX3 = 61
    BATTERYINFO = 62
    LOADWORLD = 63
    STEP = 64
    CALCOMP = 65
    TTY3 = 66
    GETAUX2 = 67
    SETSIMORIGINTH = 68
    RESETSIMTOORIGIN = 69
    SOUND = 90
    PLAYLIST = 91
    SOUNDTOG = 92
    POWER_PC = 95
    POWER_LRF = 96
    POWER_5V = 97
    POWER_12V = 98
    LATVEL = 110
    LATACCEL = 113
    RECENTERWHEELS = 120
    ACCELINFO = 123
    TORQUEINFO = 124
    POWER_AUX_PC = 125
    POWER_TOUCHSCREEN = 126
    POWER_PTZ = 127
    POWER_AUDIO = 128
    POWER_LRF2 = 129
    HEADINGINFO = 149
    ROTVEL_CLOSEDLOOP_ENABLE = 150
    SRECORD = 210
    MARCDEBUG = 211
    WHEEL_LIGHT = 212
    ABSOLUTE_MAXES = 213
    SAFETY_STATE_INFO = 214
    SAFETY_SET_STATE = 215
    SAFETY_DISABLE_POWER_OFF_TIMER = 216
    SAFETY_ZONE_ACTIVE = 217
    WHEELINFO_REQUEST = 218
    MARC_CONFIG_SET = 219
    MARC_CONFIG_GET = 220
    SIM_SET_POSE = 224
    SIM_RESET = 225
    SIM_MODEL_CONFIG = 226
    SIM_LRF_ENABLE = 230
    SIM_LRF_SET_FOV_START = 231
    SIM_LRF_SET_FOV_END = 232
    SIM_LRF_SET_RES = 233
    SIM_CTRL = 236
    SIM_STAT = 237
    SIM_MESSAGE = 238
    SIM_EXIT = 239
    BATTEST = 250
    POWERONLIKE_RESET = 253
    # aliases: the handshake reuses 0/1/2, and a few numbers carry two meanings
    SYNC0 = 0
    SYNC1 = 1
    SYNC2 = 2
    SETLATV = 0
    SEEKURIMU = 26
    LOADPARAM = 61
    ENDSIM = 62
    POWER_24V = 98

    @property
    def arg_kind(self) -> ArgKind:
        """The shape of this command's argument."""
        return _SPECS[self][0]

    @property
    def arg_range(self) -> tuple[int, int] | None:
        """Inclusive (low, high) of an integer argument, or None for non-integer arguments."""
        return _SPECS[self][1]


_S16 = (-32768, 32767)
_U15 = (0, 32767)
_U16 = (0, 65535)
_BOOL = (0, 1)
_REQ = (0, 2)  # stop / once / continuous
_BAUD = (0, 4)


def _spec_table() -> dict[Command, tuple[ArgKind, tuple[int, int] | None]]:
    n, i, o, s, d = ArgKind.NONE, ArgKind.INT, ArgKind.OPT_INT, ArgKind.STR, ArgKind.DATA
    c = Command
    table: dict[Command, tuple[ArgKind, tuple[int, int] | None]] = {
        c.PULSE: (n, None), c.OPEN: (o, _U15), c.CLOSE: (o, _U15), c.POLLING: (s, None),
        c.ENABLE: (i, _BOOL), c.SETA: (i, _S16), c.SETV: (i, _U15), c.SETO: (o, _U15),
        c.MOVE: (i, _S16), c.ROTATE: (i, _S16), c.SETRV: (i, _U15), c.VEL: (i, _S16),
        c.HEAD: (i, _S16), c.DHEAD: (i, _S16), c.SAY: (s, None), c.JOYINFO: (i, _REQ),
        c.CONFIG: (o, _U15), c.ENCODER: (i, _U15), c.SETRVDIR: (i, _S16), c.RVEL: (i, _S16),
        c.DCHEAD: (i, _S16), c.SETRA: (i, _S16), c.IMUREQUEST: (i, _REQ), c.SONAR: (i, _U15),
        c.STOP: (o, _U15), c.DIGOUT: (i, _U16), c.VEL2: (ArgKind.VEL2, None), c.GRIPPER: (i, _S16),
        c.ADSEL: (i, _U15), c.GRIPPERVAL: (i, _S16), c.GRIPPERPACREQUEST: (i, _REQ),
        c.IOREQUEST: (i, _REQ), c.PTUPOS: (i, _U16), c.TTY2: (s, None), c.GETAUX: (i, (0, 200)),
        c.BUMPSTALL: (i, (0, 3)), c.TCM2: (i, _S16), c.JOYDRIVE: (i, _BOOL), c.MOVINGBLINK: (i, _BOOL),
        c.HOSTBAUD: (i, _BAUD), c.AUX1BAUD: (i, _BAUD), c.AUX2BAUD: (i, _BAUD), c.ESTOP: (o, _BOOL),
        c.ESTALL: (o, _S16), c.GYRO: (i, _REQ), c.TTY4: (s, None), c.GETAUX3: (i, (0, 200)),
        c.BATTERYINFO: (i, _REQ), c.LOADWORLD: (s, None), c.STEP: (n, None), c.CALCOMP: (i, _S16),
        c.TTY3: (s, None), c.GETAUX2: (i, (0, 200)), c.SETSIMORIGINTH: (i, _S16),
        c.RESETSIMTOORIGIN: (n, None), c.SOUND: (i, _U15), c.PLAYLIST: (i, _U15),
        c.SOUNDTOG: (i, _BOOL), c.LATVEL: (i, _S16), c.LATACCEL: (i, _S16),
        c.RECENTERWHEELS: (n, None), c.ACCELINFO: (i, _REQ), c.TORQUEINFO: (i, _REQ),
        c.HEADINGINFO: (i, _REQ), c.ROTVEL_CLOSEDLOOP_ENABLE: (i, _BOOL), c.SRECORD: (i, _S16),
        c.MARCDEBUG: (s, None), c.WHEEL_LIGHT: (d, None), c.ABSOLUTE_MAXES: (d, None),
        c.SAFETY_STATE_INFO: (i, _REQ), c.SAFETY_SET_STATE: (i, _U16),
        c.SAFETY_DISABLE_POWER_OFF_TIMER: (i, _BOOL), c.SAFETY_ZONE_ACTIVE: (i, _U15),
        c.WHEELINFO_REQUEST: (i, _U15), c.MARC_CONFIG_SET: (d, None), c.MARC_CONFIG_GET: (o, _U15),
        c.SIM_SET_POSE: (d, None), c.SIM_RESET: (n, None), c.SIM_MODEL_CONFIG: (d, None),
        c.SIM_LRF_ENABLE: (i, _REQ), c.SIM_LRF_SET_FOV_START: (i, _S16),
        c.SIM_LRF_SET_FOV_END: (i, _S16), c.SIM_LRF_SET_RES: (i, _U15), c.SIM_CTRL: (d, None),
        c.SIM_STAT: (o, _S16), c.SIM_MESSAGE: (s, None), c.SIM_EXIT: (i, _S16),
        c.BATTEST: (n, None), c.POWERONLIKE_RESET: (n, None),
    }
    for power in (c.POWER_PC, c.POWER_LRF, c.POWER_5V, c.POWER_12V, c.POWER_AUX_PC,
                  c.POWER_TOUCHSCREEN, c.POWER_PTZ, c.POWER_AUDIO, c.POWER_LRF2):
        table[power] = (i, _BOOL)
    return table


_SPECS = _spec_table()
assert set(_SPECS) == set(Command), "every command needs an argument spec"

#: Host-port rates by HOSTBAUD index.
BAUD_RATES = (9600, 19200, 38400, 57600, 115200)


def baud_index(baud: int) -> int:
    """The HOSTBAUD argument for a serial rate (9600, 19200, 38400, 57600 or 115200)."""
    try:
        return BAUD_RATES.index(baud)
    except ValueError:
        raise ValueError(f"HOSTBAUD: {baud} baud is not one of {BAUD_RATES}") from None


def _int_arg(value: int) -> bytes:
    if value >= 0:
        return bytes((INTARG, value & 0xFF, value >> 8))
    mag = -value
    return bytes((NINTARG, mag & 0xFF, mag >> 8))


def pack_vel2(left: int, right: int) -> int:
    """Combine VEL2 wheel units (each -128..127) into the signed 16-bit value sent as the argument."""
    for side, v in (("left", left), ("right", right)):
        if not isinstance(v, int) or isinstance(v, bool) or not -128 <= v <= 127:
            raise ValueError(f"VEL2: {side} wheel value {v!r} is not an integer in -128..127")
    word = ((left & 0xFF) << 8) | (right & 0xFF)
    return word - 0x10000 if word & 0x8000 else word


def unpack_vel2(value: int) -> tuple[int, int]:
    """Split a VEL2 argument into (left, right) signed wheel units."""
    word = value & 0xFFFF
    left, right = word >> 8, word & 0xFF
    return (left - 256 if left > 127 else left, right - 256 if right > 127 else right)


def _name(cmd: int) -> str:
    try:
        return Command(cmd).name
    except ValueError:
        return f"command {cmd}"


def encode_command(cmd: Command | int, arg: int | tuple[int, int] | str | bytes | None = None) -> bytes:
    """Encode a client command packet.

    ``arg`` by the command's :attr:`Command.arg_kind`: None for NONE; an int in :attr:`Command.arg_range`
    for INT (and optionally for OPT_INT); ``(left, right)`` wheel units for VEL2; a ``str`` (ASCII, sent
    with a trailing NUL as ARIA's comStr does) or ``bytes`` (sent as-is) for STR; ``bytes`` for DATA.
    Raises ValueError naming the command and what it accepts.
    """
    try:
        command = Command(cmd)
    except ValueError:
        raise ValueError(f"{cmd!r} is not an ARCOS command number") from None
    kind, rng = _SPECS[command]
    name = command.name
    if kind is ArgKind.NONE:
        if arg is not None:
            raise ValueError(f"{name} takes no argument, got {arg!r}")
        return encode_packet(command)
    if kind in (ArgKind.INT, ArgKind.OPT_INT):
        if arg is None:
            if kind is ArgKind.OPT_INT:
                return encode_packet(command)
            raise ValueError(f"{name} needs an integer argument in {rng[0]}..{rng[1]}")
        if not isinstance(arg, int) or isinstance(arg, bool):
            raise ValueError(f"{name} takes an integer in {rng[0]}..{rng[1]}, got {arg!r}")
        if not rng[0] <= arg <= rng[1]:
            raise ValueError(f"{name} argument {arg} is outside {rng[0]}..{rng[1]}")
        return encode_packet(command, _int_arg(arg))
    if kind is ArgKind.VEL2:
        if not isinstance(arg, tuple) or len(arg) != 2:
            raise ValueError(f"VEL2 takes (left, right) wheel units, each -128..127, got {arg!r}")
        return encode_packet(command, _int_arg(pack_vel2(*arg)))
    if kind is ArgKind.STR:
        if isinstance(arg, str):
            try:
                raw, tail = arg.encode("ascii"), b"\x00"
            except UnicodeEncodeError:
                raise ValueError(f"{name} string {arg!r} is not ASCII") from None
        elif isinstance(arg, (bytes, bytearray)):
            raw, tail = bytes(arg), b""
        else:
            raise ValueError(f"{name} takes a string or bytes of at most {MAX_STRING}, got {arg!r}")
        if len(raw) > MAX_STRING:
            raise ValueError(f"{name} string of {len(raw)} bytes is longer than {MAX_STRING}")
        return encode_packet(command, bytes((STRARG, len(raw))) + raw + tail)
    if not isinstance(arg, (bytes, bytearray)):
        raise ValueError(f"{name} takes raw bytes (at most {PROTOCOL_PAYLOAD_LIMIT}), got {arg!r}")
    if len(arg) > PROTOCOL_PAYLOAD_LIMIT:
        raise ValueError(f"{name} data of {len(arg)} bytes is longer than {PROTOCOL_PAYLOAD_LIMIT}")
    return encode_packet(command, bytes((STRARG,)) + bytes(arg))


@dataclass(frozen=True, slots=True)
class CommandPacket:
    """A client command as the robot reads it (server side).

    ``arg`` is the integer argument (or None), ``data`` the bytes of a string/data argument (or None).
    ``command`` is None for a number outside the table.
    """

    number: int
    command: Command | None
    arg: int | None = None
    data: bytes | None = None

    @property
    def name(self) -> str:
        return _name(self.number)

    def wheels(self) -> tuple[int, int]:
        """VEL2's (left, right) wheel units."""
        if self.arg is None:
            raise ValueError(f"{self.name} carries no VEL2 argument")
        return unpack_vel2(self.arg)


def decode_command(packet: Packet) -> CommandPacket:
    """Read a client packet as a command (what the firmware does with it).

    Raises ValueError for a malformed argument (unknown argument-type byte, truncated integer, a
    string whose length byte overruns the packet); the firmware ignores such packets.
    """
    try:
        command: Command | None = Command(packet.type)
    except ValueError:
        command = None
    p = packet.payload
    if not p:
        return CommandPacket(packet.type, command)
    tag = p[0]
    if tag in (INTARG, NINTARG):
        if len(p) < 3:
            raise ValueError(f"{_name(packet.type)}: integer argument truncated ({len(p) - 1} of 2 bytes)")
        mag = p[1] | (p[2] << 8)
        return CommandPacket(packet.type, command, mag if tag == INTARG else -mag)
    if tag == STRARG:
        body = p[1:]
        if command is not None and command.arg_kind is ArgKind.STR:
            if not body or body[0] > len(body) - 1:
                raise ValueError(f"{_name(packet.type)}: string length byte overruns the packet")
            return CommandPacket(packet.type, command, data=bytes(body[1:1 + body[0]]))
        return CommandPacket(packet.type, command, data=bytes(body))
    raise ValueError(f"{_name(packet.type)}: unknown argument type byte 0x{tag:02X}")
