"""The command table: every command and legal argument round-trips; bad arguments are refused clearly."""
import pytest
from hypothesis import given
from hypothesis import strategies as st

from aria_link.protocol import ArgKind, Command, PacketParser, decode_command, encode_command
from aria_link.protocol.framing import Packet

ALL_COMMANDS = sorted(set(Command), key=int)


def legal_args(cmd: Command):
    kind, rng = cmd.arg_kind, cmd.arg_range
    if kind is ArgKind.NONE:
        return st.none()
    if kind is ArgKind.INT:
        return st.integers(*rng)
    if kind is ArgKind.OPT_INT:
        return st.none() | st.integers(*rng)
    if kind is ArgKind.VEL2:
        return st.tuples(st.integers(-128, 127), st.integers(-128, 127))
    if kind is ArgKind.STR:
        return st.text(st.characters(min_codepoint=1, max_codepoint=127), max_size=199) | st.binary(max_size=199)
    return st.binary(max_size=200)


@given(st.sampled_from(ALL_COMMANDS).flatmap(lambda c: st.tuples(st.just(c), legal_args(c))))
def test_every_command_and_legal_argument_round_trips(case):
    cmd, arg = case
    frame = encode_command(cmd, arg)
    assert len(frame) <= 3 + 1 + 202 + 2
    (packet,) = PacketParser().feed(frame)
    got = decode_command(packet)
    assert got.number == int(cmd) and got.command is cmd
    if arg is None:
        assert got.arg is None and got.data is None
    elif cmd.arg_kind is ArgKind.VEL2:
        assert got.wheels() == arg
    elif isinstance(arg, str):
        assert got.data == arg.encode("ascii")
    elif isinstance(arg, bytes):
        assert got.data == arg
    else:
        assert got.arg == arg


@pytest.mark.parametrize("cmd, arg, words", [
    (Command.VEL, 40000, ["VEL", "-32768..32767"]),
    (Command.ENABLE, 2, ["ENABLE", "0..1"]),
    (Command.HOSTBAUD, 5, ["HOSTBAUD", "0..4"]),
    (Command.SETV, -5, ["SETV", "0..32767"]),
    (Command.VEL, 1.5, ["VEL", "integer"]),
    (Command.VEL, None, ["VEL", "needs"]),
    (Command.PULSE, 1, ["PULSE", "no argument"]),
    (Command.VEL2, (128, 0), ["VEL2", "-128..127"]),
    (Command.VEL2, 5, ["VEL2", "(left, right)"]),
    (Command.SAY, "x" * 200, ["SAY", "199"]),
    (Command.TTY2, "h\u00e9", ["TTY2", "ASCII"]),
    (Command.SIM_SET_POSE, bytes(201), ["SIM_SET_POSE", "200"]),
    (14, None, ["14", "not an ARCOS command"]),
])
def test_bad_arguments_name_the_command_and_what_it_takes(cmd, arg, words):
    with pytest.raises(ValueError) as info:
        encode_command(cmd, arg)
    for word in words:
        assert word in str(info.value)


def test_aliases_share_numbers():
    assert Command.SYNC0 is Command.PULSE and Command.SYNC2 is Command.CLOSE
    assert int(Command.BATTERYINFO) == 62 and int(Command.POWER_24V) == 98


@pytest.mark.parametrize("payload, problem", [
    (b"\x3b\x01", "truncated"),
    (b"\x77\x01\x00", "argument type"),
    (b"\x2b\x09ab", "overruns"),
])
def test_malformed_client_packets_are_refused(payload, problem):
    with pytest.raises(ValueError, match=problem):
        decode_command(Packet.build(int(Command.SAY) if payload[0] == 0x2B else int(Command.VEL), payload))


def test_unknown_command_number_decodes_with_no_enum():
    got = decode_command(Packet.build(14, b"\x3b\x05\x00"))
    assert got.command is None and got.arg == 5 and "14" in got.name
