"""The streaming parser: any chunking, garbage, corruption; never raises; bounded memory."""
import random

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from aria_link.protocol import Packet, PacketParser, encode_packet

MAX_FRAME = 258

packets_st = st.builds(
    lambda t, p: Packet.build(t, p), st.integers(0, 255), st.binary(min_size=0, max_size=252)
)


def feed_in_chunks(parser: PacketParser, data: bytes, cuts: list[int]) -> list[Packet]:
    out: list[Packet] = []
    points = sorted({c % (len(data) + 1) for c in cuts}) + [len(data)]
    start = 0
    for point in points:
        out += parser.feed(data[start:point])
        start = point
    while parser.pending:  # the link goes quiet: the inter-byte timeout gives up on partial packets
        out += parser.flush_timeout()
    return out


def is_subsequence(wanted: list[bytes], got: list[bytes]) -> bool:
    it = iter(got)
    return all(any(w == g for g in it) for w in wanted)


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(packets_st, st.binary(max_size=40)), min_size=1, max_size=12),
       st.binary(max_size=40), st.lists(st.integers(0, 10_000), max_size=20))
def test_every_packet_the_garbage_did_not_touch_comes_back(items, lead, cuts):
    stream = lead + b"".join(pkt.frame + garbage for pkt, garbage in items)
    got = feed_in_chunks(PacketParser(), stream, cuts)
    assert is_subsequence([pkt.frame for pkt, _ in items], [p.frame for p in got])


@settings(max_examples=200)
@given(st.lists(packets_st, min_size=1, max_size=8))
def test_byte_at_a_time_equals_whole(pkts):
    stream = b"".join(p.frame for p in pkts)
    whole = PacketParser().feed(stream)
    parser = PacketParser()
    single = [p for i in range(len(stream)) for p in parser.feed(stream[i:i + 1])]
    assert whole == single == pkts
    assert [p.frame for p in single] == [p.frame for p in pkts]


@settings(max_examples=300)
@given(st.binary(max_size=3000), st.lists(st.integers(0, 5000), max_size=10))
def test_random_bytes_never_raise_and_memory_stays_bounded(data, cuts):
    parser = PacketParser()
    start = 0
    for point in sorted(c % (len(data) + 1) for c in cuts) + [len(data)]:
        for pkt in parser.feed(data[start:point]):
            assert pkt.frame == encode_packet(pkt.type, pkt.payload)  # only valid packets come out
        assert parser.pending < MAX_FRAME
        start = point
    s = parser.stats
    assert s.bytes_in == len(data)


@settings(max_examples=400)
@given(packets_st, st.data())
def test_a_corrupted_byte_is_never_accepted_as_that_packet(pkt, data):
    index = data.draw(st.integers(0, len(pkt.frame) - 1))
    flip = data.draw(st.integers(1, 255))
    corrupted = bytearray(pkt.frame)
    corrupted[index] ^= flip
    parser = PacketParser()
    got = parser.feed(bytes(corrupted)) + parser.flush_timeout()
    while parser.pending:
        got += parser.flush_timeout()
    assert all(p.frame != bytes(corrupted) for p in got)
    assert all((p.type, p.payload) != (pkt.type, pkt.payload) for p in got)


def test_doubled_header_byte_keeps_the_packet():
    pkt = encode_packet(0x32, b"\x01\x02\x03")
    parser = PacketParser()
    assert [p.frame for p in parser.feed(b"\xfa" + pkt)] == [pkt]  # ARIA would lose this one
    assert parser.stats.bad_header == 1


def test_bad_checksum_rescans_inside_the_rejected_bytes():
    real = encode_packet(0x20, b"hello")
    fake_header = b"\xfa\xfb\x20"  # claims 32 bytes, swallowing the real packet
    parser = PacketParser()
    got = parser.feed(fake_header + real + bytes(40))
    assert [p.frame for p in got] == [real]
    assert parser.stats.bad_checksum == 1


def test_impossible_length_rejected_at_once():
    real = encode_packet(0x90, bytes(8))
    parser = PacketParser()
    assert [p.frame for p in parser.feed(b"\xfa\xfb\x02" + real)] == [real]
    assert parser.stats.bad_length == 1


def test_inter_byte_timeout_abandons_a_stalled_packet():
    real = encode_packet(0x33, bytes(30))
    parser = PacketParser()
    assert parser.feed(b"\xfa\xfb\xc8\x01\x02", now=0.0) == []  # a packet that never completes
    assert parser.feed(real, now=0.05) == []  # within 100 ms: still waiting for its body
    parser2 = PacketParser()
    parser2.feed(b"\xfa\xfb\xc8\x01\x02", now=0.0)
    assert [p.frame for p in parser2.feed(real, now=0.2)] == [real]
    assert parser2.stats.timeouts == 1


def test_a_megabyte_in_one_chunk():
    rng = random.Random(7)
    frames = [encode_packet(0x32, bytes(rng.randrange(256) for _ in range(rng.randrange(80)))) for _ in range(2000)]
    stream = bytearray()
    for f in frames:
        stream += f
        stream += bytes(rng.randrange(256) for _ in range(rng.randrange(3)))
    stream = bytes(stream) * 8
    parser = PacketParser()
    got = parser.feed(stream)
    assert is_subsequence(frames * 8, [p.frame for p in got])
    assert parser.pending < MAX_FRAME
