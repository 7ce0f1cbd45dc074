"""Seeded, reproducible fault injection on an emulated link.

A fault spec is a comma-separated list of ``[DIR.]KEY=VALUE`` items (the ``--faults`` option of
``aria-emulator``)::

    drop=0.01,corrupt=0.01              1 % of bytes dropped and 1 % corrupted, both directions
    up.dup=0.001,down.delay=0.05~0.02   client->robot bytes duplicated; robot->client bytes 50..70 ms late
    stall=2@5                           the link passes nothing for 2 s, starting 5 s after it came up
    stall=0.5@3+10                      ... for 0.5 s at 3 s, 13 s, 23 s, ...
    stall=0.3@~20                       ... for 0.3 s at random times, on average every 20 s
    unplug=1.5@10                       the port disappears for 1.5 s at 10 s (pty closed / socket gone)
    seed=7                              this link's seed (otherwise the emulator's --seed)

``DIR`` is ``up`` (client to robot) or ``down`` (robot to client); without it an item applies to both.
Keys: ``drop``, ``corrupt`` (XOR with a random non-zero byte), ``dup`` (a byte sent twice): a
probability per byte; ``delay=S[~J]``: every chunk S s late plus a uniform extra of up to J s (the
order of bytes is kept, as on a serial line); ``stall=D@WHEN``: bytes in the stalled interval are
lost; ``unplug=D@WHEN`` (both directions only): the endpoint goes away and comes back. ``WHEN`` is
``T`` (once, T s after the link started), ``T+P`` (every P s from T) or ``~M`` (random, mean interval
M s). Several ``stall``/``unplug`` items may be given.

Every random draw comes from ``random.Random`` seeded with the spec's seed, the link's name and the
direction, so the same bytes through the same spec and seed come out the same.
"""
from __future__ import annotations

import heapq
import math
import random
from dataclasses import dataclass, field
from typing import Iterator, Optional


class FaultSpecError(ValueError):
    """A fault spec that cannot be parsed (the message names the item)."""


@dataclass(frozen=True)
class Schedule:
    """When a timed fault happens: windows of ``duration_s`` starting at ``start_s`` (s after the link
    started), repeated every ``period_s``, or at random intervals of mean ``mean_interval_s``."""

    duration_s: float
    start_s: float = 0.0
    period_s: Optional[float] = None
    mean_interval_s: Optional[float] = None

    def windows(self, rng: random.Random) -> Iterator[tuple[float, float]]:
        """The (start, end) windows in time order (s after the link started)."""
        if self.mean_interval_s is not None:
            t = 0.0
            while True:
                t += rng.expovariate(1.0 / self.mean_interval_s)
                yield (t, t + self.duration_s)
                t += self.duration_s
        elif self.period_s is not None:
            k = 0
            while True:
                s = self.start_s + k * self.period_s
                yield (s, s + self.duration_s)
                k += 1
        else:
            yield (self.start_s, self.start_s + self.duration_s)

    def __str__(self) -> str:
        if self.mean_interval_s is not None:
            return f"{self.duration_s:g}@~{self.mean_interval_s:g}"
        if self.period_s is not None:
            return f"{self.duration_s:g}@{self.start_s:g}+{self.period_s:g}"
        return f"{self.duration_s:g}@{self.start_s:g}"

    @classmethod
    def parse(cls, text: str) -> "Schedule":
        try:
            dur, when = text.split("@", 1)
            d = float(dur)
            if when.startswith("~"):
                m = float(when[1:])
                if m <= 0:
                    raise ValueError
                out = cls(d, mean_interval_s=m)
            elif "+" in when:
                start, period = when.split("+", 1)
                p = float(period)
                if p <= d:
                    raise ValueError
                out = cls(d, float(start), period_s=p)
            else:
                out = cls(d, float(when))
        except ValueError:
            raise FaultSpecError(f"timing {text!r}: expected D@T, D@T+P (P > D) or D@~M, in seconds") from None
        if d <= 0 or out.start_s < 0:
            raise FaultSpecError(f"timing {text!r}: duration must be > 0 and start >= 0")
        return out


@dataclass(frozen=True)
class DirectionFaults:
    """Faults on one direction of a link (probabilities per byte, times in s)."""

    drop: float = 0.0
    corrupt: float = 0.0
    dup: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    stalls: tuple[Schedule, ...] = ()

    @property
    def active(self) -> bool:
        return bool(self.drop or self.corrupt or self.dup or self.delay_s or self.jitter_s or self.stalls)


@dataclass(frozen=True)
class FaultSpec:
    """Faults of one link: per direction (``up`` client->robot, ``down`` robot->client), unplugs, seed."""

    up: DirectionFaults = field(default_factory=DirectionFaults)
    down: DirectionFaults = field(default_factory=DirectionFaults)
    unplugs: tuple[Schedule, ...] = ()
    seed: Optional[int] = None

    @property
    def active(self) -> bool:
        return self.up.active or self.down.active or bool(self.unplugs)

    @classmethod
    def parse(cls, text: str | None) -> "FaultSpec":
        """Parse a spec string (see the module docstring); an empty string means no faults."""
        dirs = {"up": {}, "down": {}}
        stalls: dict[str, list[Schedule]] = {"up": [], "down": []}
        unplugs: list[Schedule] = []
        seed = None
        for item in (text or "").split(","):
            item = item.strip()
            if not item:
                continue
            if "=" not in item:
                raise FaultSpecError(f"fault item {item!r}: expected KEY=VALUE")
            key, value = (s.strip() for s in item.split("=", 1))
            targets = ["up", "down"]
            if "." in key:
                d, key = key.split(".", 1)
                if d not in dirs:
                    raise FaultSpecError(f"fault item {item!r}: direction must be 'up' or 'down'")
                targets = [d]
            if key in ("drop", "corrupt", "dup"):
                try:
                    p = float(value)
                except ValueError:
                    p = -1.0
                if not 0.0 <= p <= 1.0:
                    raise FaultSpecError(f"fault item {item!r}: {key} is a probability in 0..1")
                for d in targets:
                    dirs[d][key] = p
            elif key == "delay":
                try:
                    s, _, j = value.partition("~")
                    delay, jitter = float(s), float(j or 0.0)
                    if delay < 0 or jitter < 0:
                        raise ValueError
                except ValueError:
                    raise FaultSpecError(f"fault item {item!r}: delay is S or S~J seconds, >= 0") from None
                for d in targets:
                    dirs[d]["delay_s"], dirs[d]["jitter_s"] = delay, jitter
            elif key == "stall":
                sched = _schedule(item, value)
                for d in targets:
                    stalls[d].append(sched)
            elif key == "unplug":
                if len(targets) != 2:
                    raise FaultSpecError(f"fault item {item!r}: unplug takes both directions (no up./down.)")
                unplugs.append(_schedule(item, value))
            elif key == "seed":
                try:
                    seed = int(value)
                except ValueError:
                    raise FaultSpecError(f"fault item {item!r}: seed is an integer") from None
            else:
                raise FaultSpecError(
                    f"fault item {item!r}: unknown key {key!r} (drop, corrupt, dup, delay, stall, unplug, seed)")
        return cls(
            up=DirectionFaults(stalls=tuple(stalls["up"]), **dirs["up"]),
            down=DirectionFaults(stalls=tuple(stalls["down"]), **dirs["down"]),
            unplugs=tuple(unplugs), seed=seed,
        )

    def __str__(self) -> str:
        items = []
        for name, d in (("up", self.up), ("down", self.down)):
            for key in ("drop", "corrupt", "dup"):
                if getattr(d, key):
                    items.append(f"{name}.{key}={getattr(d, key):g}")
            if d.delay_s or d.jitter_s:
                items.append(f"{name}.delay={d.delay_s:g}~{d.jitter_s:g}")
            items += [f"{name}.stall={s}" for s in d.stalls]
        items += [f"unplug={s}" for s in self.unplugs]
        if self.seed is not None:
            items.append(f"seed={self.seed}")
        return ",".join(items)


def _schedule(item: str, value: str) -> Schedule:
    try:
        return Schedule.parse(value)
    except FaultSpecError as exc:
        raise FaultSpecError(f"fault item {item!r}: {exc}") from None


@dataclass
class FaultStats:
    """What a direction's injector did (bytes)."""

    bytes_in: int = 0
    dropped: int = 0
    corrupted: int = 0
    duplicated: int = 0
    stalled: int = 0
    delayed_chunks: int = 0


class _Windows:
    """The merged, lazily generated time windows of several schedules (absolute s)."""

    def __init__(self, schedules: tuple[Schedule, ...], t0: float, rng: random.Random) -> None:
        self._heap: list[tuple[float, float, int]] = []
        self._iters = [s.windows(rng) for s in schedules]
        self._t0 = t0
        for i, it in enumerate(self._iters):
            self._push(i)

    def _push(self, i: int) -> None:
        w = next(self._iters[i], None)
        if w is not None:
            heapq.heappush(self._heap, (self._t0 + w[0], self._t0 + w[1], i))

    def active(self, now: float) -> bool:
        """Is ``now`` inside a window? (Windows that ended are forgotten.)"""
        heap = self._heap
        while heap and heap[0][1] <= now:
            _, _, i = heapq.heappop(heap)
            self._push(i)
        return any(s <= now < e for s, e, _ in heap)

    def next_edge(self, now: float) -> float:
        """The next window start or end after ``now`` (inf if none)."""
        best = math.inf
        for s, e, _ in self._heap:
            best = min(best, s if s > now else e if e > now else math.inf)
        return best


class ByteFaults:
    """Applies one direction's faults to a byte stream: :meth:`push` bytes in, :meth:`pop_due` them out."""

    def __init__(self, spec: DirectionFaults, rng: random.Random, t0: float) -> None:
        self.spec = spec
        self.stats = FaultStats()
        self._rng = rng
        self._stalls = _Windows(spec.stalls, t0, random.Random(rng.random()))
        self._queue: list[tuple[float, int, bytes]] = []
        self._order = 0
        self._last_release = -math.inf

    def push(self, data: bytes, now: float) -> Optional[bytes]:
        """Take bytes sent at ``now``; return what passes at once (None if it is held or lost)."""
        s, st = self.spec, self.stats
        st.bytes_in += len(data)
        if s.stalls and self._stalls.active(now):
            st.stalled += len(data)
            return None
        if s.drop or s.corrupt or s.dup:
            rng = self._rng
            out = bytearray()
            p_drop, p_bad = s.drop, s.drop + s.corrupt
            for b in data:
                r = rng.random()
                if r < p_drop:
                    st.dropped += 1
                    continue
                if r < p_bad:
                    b ^= rng.randrange(1, 256)
                    st.corrupted += 1
                out.append(b)
                if s.dup and rng.random() < s.dup:
                    out.append(b)
                    st.duplicated += 1
            data = bytes(out)
        if not data:
            return None
        if s.delay_s or s.jitter_s:
            t = now + s.delay_s + (self._rng.uniform(0.0, s.jitter_s) if s.jitter_s else 0.0)
            t = max(t, self._last_release)
            self._last_release = t
            heapq.heappush(self._queue, (t, self._order, data))
            self._order += 1
            st.delayed_chunks += 1
            return None
        return data

    def pop_due(self, now: float) -> list[bytes]:
        """Held chunks whose time has come, in order."""
        out = []
        q = self._queue
        while q and q[0][0] <= now + 1e-12:
            out.append(heapq.heappop(q)[2])
        return out

    def next_due(self, now: float) -> float:
        t = self._queue[0][0] if self._queue else math.inf
        return t

    def clear(self) -> None:
        """Forget held bytes (the link went away)."""
        self._queue.clear()


def direction_rng(seed: int, link: str, direction: str) -> random.Random:
    """The random stream of one direction of one link (reproducible across runs and platforms)."""
    return random.Random(f"aria-emu:{seed}:{link}:{direction}")


__all__ = ["ByteFaults", "DirectionFaults", "FaultSpec", "FaultSpecError", "FaultStats", "Schedule",
           "direction_rng"]
