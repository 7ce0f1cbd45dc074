"""The ARCOS client-server protocol as pure bytes: framing, parser, commands, server records, odometry.

Nothing in this package performs I/O; the client and the emulator both build on it.
"""
from .commands import (
    BAUD_RATES, INTARG, MAX_STRING, NINTARG, STRARG, ArgKind, Command, CommandPacket, baud_index,
    decode_command, encode_command, pack_vel2, unpack_vel2,
)
from .framing import (
    HEADER, INTER_BYTE_TIMEOUT_S, MAX_PAYLOAD, PROTOCOL_PAYLOAD_LIMIT, Packet, PacketParser, ParserStats,
    checksum, encode_packet,
)
from .odometry import OdometryTracker
from .records import (
    CONFIG_FIELDS, CONFIG_TYPE, ENCODER_TYPE, IO_TYPE, RESET_TYPES, SYNC_TYPES, ConfigRecord,
    EncoderRecord, IoRecord, ServerRecord, SyncReply, decode, decode_config,
)
from .sip import (
    SIP_MOVING, SIP_STOPPED, TAIL_GROUPS, ChargeState, FaultFlags, Flags3, MalformedPacket, MotorSip,
    SipFlags, decode_sip,
)

__all__ = [name for name in dir() if not name.startswith("_")]
