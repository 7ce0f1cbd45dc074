"""Server records: encode -> frame -> parse -> decode gives the record back; SI views use the profile."""
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from aria_link.profiles import load_profile
from aria_link.protocol import (
    CONFIG_FIELDS, TAIL_GROUPS, ConfigRecord, EncoderRecord, IoRecord, MalformedPacket, MotorSip, Packet,
    PacketParser, SyncReply, decode,
)

U8, S8, U16, S16 = st.integers(0, 255), st.integers(-128, 127), st.integers(0, 0xFFFF), st.integers(-32768, 32767)
TAIL_VALUES = {
    "gripper_port": U16, "analog": U8, "digital_in": U8, "digital_out": U8, "battery_x10": U16,
    "charge_state": U8, "rotvel_x10": S16, "fault_flags": U16, "lat_vel": S16, "temperature": S8,
    "state_of_charge": S8, "controller_time_us": st.integers(0, 2**32 - 1), "flags3": st.integers(0, 2**32 - 1),
}


def roundtrip(frame: bytes, profile=None):
    (packet,) = PacketParser().feed(frame)
    return decode(packet, profile)


@st.composite
def sips(draw):
    n_groups = draw(st.integers(0, len(TAIL_GROUPS)))
    tail = {}
    for names, _ in TAIL_GROUPS[:n_groups]:
        for name in names:
            tail[name] = draw(TAIL_VALUES[name])
    return MotorSip(
        moving=draw(st.booleans()), x_raw=draw(st.integers(0, 0x7FFF)), y_raw=draw(st.integers(0, 0x7FFF)),
        th_raw=draw(st.integers(0, 4095)), left_vel_raw=draw(S16), right_vel_raw=draw(S16),
        battery_raw=draw(U8), stall_bumpers=draw(U16), control_raw=draw(S16), flags=draw(U16),
        compass_raw=draw(U8),
        sonar=tuple(draw(st.lists(st.tuples(st.integers(0, 31), U16), max_size=16))),
        **tail,
    )


@given(sips())
def test_sip_round_trip(sip):
    back = roundtrip(sip.encode())
    assert back == sip
    assert back.tail_groups == sip.tail_groups


@st.composite
def configs(draw):
    count = draw(st.integers(1, len(CONFIG_FIELDS)))
    values = {}
    kinds = {
        "s": st.text(st.characters(min_codepoint=1, max_codepoint=255), max_size=12),
        "B": U8, "b": S8, "H": U16, "h": S16, "I": st.integers(0, 2**32 - 1),
    }
    for name, code in CONFIG_FIELDS[:count]:
        values[name] = draw(kinds[code])
    return ConfigRecord(**values)


@given(configs())
def test_config_round_trip(cfg):
    assert roundtrip(cfg.encode()) == cfg


@given(st.binary(max_size=6), st.binary(max_size=6), st.lists(U16, max_size=8))
def test_io_round_trip(din, dout, analog):
    record = IoRecord(din, dout, tuple(analog))
    assert roundtrip(record.encode()) == record


@given(st.integers(-2**31, 2**31 - 1), st.integers(-2**31, 2**31 - 1))
def test_encoder_round_trip(left, right):
    assert roundtrip(EncoderRecord(left, right).encode()) == EncoderRecord(left, right)


@given(st.text(st.characters(min_codepoint=1, max_codepoint=255), max_size=20),
       st.text(st.characters(min_codepoint=1, max_codepoint=255), max_size=20),
       st.text(st.characters(min_codepoint=1, max_codepoint=255), max_size=20))
def test_sync2_round_trip(name, robot_type, subtype):
    reply = SyncReply(2, name, robot_type, subtype)
    assert roundtrip(reply.encode()) == reply


def test_si_views_use_the_old_controllers_factors():
    amigo = load_profile("amigo")  # DistConvFactor 0.5083 mm/unit, VelConvFactor 0.6154 mm/s per unit
    sip = MotorSip(False, 2000, 100, 2048, 100, 300, 120, 0x0101, 2048, 0x0003, 0, ((2, 1000),))
    back = roundtrip(sip.encode(), amigo)
    assert back.x_m == pytest.approx(2000 * 0.5083e-3)
    assert back.v_mps == pytest.approx(200 * 0.6154e-3)
    # no rotvel tail: (right - left)/2 * DiffConvFactor (0.011) on mm/s values
    assert back.w_radps == pytest.approx((300 - 100) * 0.6154 / 2 * 0.011)
    assert back.th_rad == pytest.approx(math.pi)
    assert back.left_stalled and back.right_stalled and back.stalled
    assert back.motors_enabled and back.sonar_enabled and not back.estop
    assert back.battery_v == pytest.approx(12.0)


def test_bumper_bits():
    sip = MotorSip(False, 0, 0, 0, 0, 0, 0, (1 << 9) | (1 << 11) | (1 << 1), 0, 0, 0)
    assert sip.front_bumpers == 0b101 and sip.rear_bumpers == 0b1 and not sip.stalled


def test_si_values_need_a_profile():
    sip = roundtrip(MotorSip(False, 1, 2, 3, 0, 0, 0, 0, 0, 0, 0).encode())
    with pytest.raises(ValueError, match="profile"):
        sip.x_m


def test_unknown_types_come_back_as_packets():
    pkt = Packet.build(0x98, b"\x01\x02")
    assert roundtrip(pkt.frame) == pkt


@pytest.mark.parametrize("type_, payload, problem", [
    (0x32, bytes(10), "shorter than the 19"),
    (0x33, bytes(18) + b"\x05", "sonar"),
    (0x90, bytes(4), "shorter than 8"),
    (0xF0, b"\x05\x01", "counts"),
    (0x02, b"Emu\x00Pioneer", "subtype"),
    (0x20, b"Pioneer", "NUL"),
])
def test_malformed_known_packets(type_, payload, problem):
    with pytest.raises(MalformedPacket, match=problem):
        roundtrip(Packet.build(type_, payload).frame)
