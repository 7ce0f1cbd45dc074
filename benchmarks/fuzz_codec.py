"""Seeded fuzzing of the packet parser with random and mutated streams.

Two kinds of stream, alternating in blocks: pure random bytes, and streams of valid packets of which
some are mutated (a byte flipped, dropped or inserted, a header doubled, the length byte changed) and
some left untouched, with random garbage between packets and random chunk boundaries. Reports
exceptions (must be none), the parser's largest held-back buffer and Python heap peak (memory must
stay bounded), and the share of untouched packets recovered (must be all).

Run: python benchmarks/fuzz_codec.py [--bytes 10000000] [--seed 1]
"""
from __future__ import annotations

import argparse
import random
import time
import tracemalloc

from aria_link.protocol import PacketParser, encode_packet


def mutate(frame: bytes, rng: random.Random) -> bytes:
    b = bytearray(frame)
    kind = rng.randrange(5)
    i = rng.randrange(len(b))
    if kind == 0:
        b[i] ^= rng.randrange(1, 256)
    elif kind == 1:
        del b[i]
    elif kind == 2:
        b.insert(i, rng.randrange(256))
    elif kind == 3:
        b.insert(0, 0xFA)
        return bytes(b)  # a doubled header byte leaves the packet intact and recoverable
    else:
        b[2] = rng.randrange(256)
    return bytes(b)


def packet_block(rng: random.Random, size: int) -> tuple[bytes, list[bytes]]:
    out = bytearray()
    untouched: list[bytes] = []
    while len(out) < size:
        frame = encode_packet(rng.randrange(256), rng.randbytes(rng.randrange(0, 120)))
        roll = rng.random()
        if roll < 0.2:
            mutated = mutate(frame, rng)
            out += mutated
            if mutated[1:] == frame:  # doubled header: the packet itself is untouched
                untouched.append(frame)
        else:
            out += frame
            untouched.append(frame)
        if rng.random() < 0.3:
            out += rng.randbytes(rng.randrange(1, 12))
    return bytes(out), untouched


def run(total: int, seed: int) -> dict[str, float]:
    rng = random.Random(seed)
    parser = PacketParser()
    exceptions = fed = expected = recovered = max_pending = 0
    tracemalloc.start()
    start = time.perf_counter()
    block = 0
    while fed < total:
        size = min(100_000, total - fed)
        if block % 2:
            data, untouched = rng.randbytes(size), []
        else:
            data, untouched = packet_block(rng, size)
        block += 1
        got: list[bytes] = []
        try:
            pos = 0
            while pos < len(data):
                step = rng.choice((1, 7, 64, 1000, 65536))
                got += [p.frame for p in parser.feed(data[pos:pos + step])]
                max_pending = max(max_pending, parser.pending)
                pos += step
            while parser.pending:  # link quiet between blocks: the inter-byte timeout fires
                got += [p.frame for p in parser.flush_timeout()]
        except Exception:  # noqa: BLE001 - counting is the point
            exceptions += 1
            parser = PacketParser()
        it = iter(got)
        expected += len(untouched)
        recovered += sum(1 for frame in untouched if any(frame == g for g in it))
        fed += len(data)
    elapsed = time.perf_counter() - start
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return dict(bytes=fed, seconds=elapsed, exceptions=exceptions, max_pending=max_pending,
                heap_peak_kib=peak / 1024, untouched=expected, recovered=recovered,
                stats=parser.stats)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bytes", type=int, default=10_000_000, help="total bytes to feed")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    r = run(args.bytes, args.seed)
    share = r["recovered"] / r["untouched"] if r["untouched"] else 1.0
    print(f"fed {r['bytes']:,} bytes in {r['seconds']:.1f} s (seed {args.seed})")
    print(f"exceptions: {r['exceptions']} (must be 0)")
    print(f"largest held-back buffer: {r['max_pending']} bytes (bound 257); heap peak {r['heap_peak_kib']:.0f} KiB")
    print(f"untouched packets recovered: {r['recovered']:,} of {r['untouched']:,} = {share:.6%} (must be all)")
    print(f"parser stats: {r['stats']}")


if __name__ == "__main__":
    main()
