"""``rhlf collect``: the recordings of one run's processes gathered and merged into one file, ordered by team time.

:func:`sources_from_config` lists where a lab configuration's processes leave their recordings (the group
server's and each agent's file in the log folder, :func:`rhlf.runtime.lab.recording_name`; on the agent's
``robots.NAME.host`` when it names one, fetched with ``scp``). :func:`fetch` copies the remote ones into a
folder; :func:`merge` writes one MCAP file: every message of every input in team-time order, a channel per
topic (the same topic from two processes becomes one channel), each input's metadata records and a
``collected`` record naming the inputs. A message two processes both recorded (the same bytes on the same
topic at the same time; a bus message received by two processes) is kept once.
"""
from __future__ import annotations

import heapq
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

from .reader import MCAP_MAGIC, RecordingError


#: Team time (ns) within which the same message recorded by two processes counts as one.
DUPLICATE_WINDOW_NS = 10_000_000_000


@dataclass(frozen=True)
class Source:
    """Where one recording is: a local path, or ``host`` and a path there (fetched with scp)."""

    path: str
    host: str | None = None

    def __str__(self) -> str:
        return f"{self.host}:{self.path}" if self.host else self.path


def parse_source(text: str) -> Source:
    """``PATH`` or ``HOST:PATH`` (``user@host:path`` as scp takes it; a local path with a colon: ``./a:b``)."""
    head, sep, tail = text.partition(":")
    if sep and head and "/" not in head and not Path(text).exists():
        return Source(tail, head)
    return Source(text)


def sources_from_config(cfg, log_dir: str | Path) -> list[Source]:
    """The recordings a lab run leaves: the server's and every agent's (see the module docstring)."""
    from rhlf.runtime.lab import recording_name
    out = [Source(str(Path(log_dir) / recording_name(cfg, "server")))]
    for name, rc in cfg.robots.items():
        path = str(Path(log_dir) / recording_name(cfg, "agent", name))
        local = rc.host in (None, "", "localhost", "127.0.0.1")
        out.append(Source(path, None if local else rc.host))
    return out


def fetch(sources: Iterable[Source], into: str | Path) -> list[Path]:
    """Local paths of the recordings: local files as they are (a folder: its ``*.mcap`` files), remote ones
    copied into ``into`` with scp. A missing file raises :class:`RecordingError` naming it."""
    into = Path(into)
    out: list[Path] = []
    for s in sources:
        if s.host is None:
            p = Path(s.path)
            if p.is_dir():
                found = sorted(p.glob("*.mcap"))
                if not found:
                    raise RecordingError(f"{p}: no .mcap recordings in this folder")
                out += found
            elif p.is_file():
                out.append(p)
            else:
                raise RecordingError(f"no recording {p}")
            continue
        if shutil.which("scp") is None:
            raise RecordingError(f"{s}: fetching from another machine needs scp (OpenSSH)")
        into.mkdir(parents=True, exist_ok=True)
        local = into / f"{s.host.replace('@', '_')}_{Path(s.path).name}"
        done = subprocess.run(["scp", "-q", "-o", "BatchMode=yes", f"{s.host}:{s.path}", str(local)],
                              capture_output=True, text=True, timeout=300)
        if done.returncode != 0:
            raise RecordingError(f"{s}: scp failed: {done.stderr.strip() or f'status {done.returncode}'}")
        out.append(local)
    return out


def _messages(path: Path) -> Iterator[tuple]:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    try:
        with open(path, "rb") as f:
            if f.read(8) != MCAP_MAGIC:
                raise RecordingError(f"{path}: not an MCAP recording")
            f.seek(0)
            for schema, channel, msg in make_reader(f).iter_messages(log_time_order=True):
                yield msg.log_time, str(path), schema, channel, msg
    except (McapError, EOFError) as exc:
        raise RecordingError(f"{path}: unreadable MCAP recording ({exc})") from exc


def _metadata(path: Path):
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        return [(m.name, dict(m.metadata)) for m in make_reader(f).iter_metadata()]


@dataclass
class MergeResult:
    """The merged file, how many messages it has, and how many duplicates were left out."""

    path: Path
    messages: int
    duplicates: int


def merge(inputs: list[Path], out: str | Path) -> MergeResult:
    """Merge ``inputs`` into ``out`` (see the module docstring)."""
    from mcap.writer import CompressionType, Writer
    inputs = [Path(p) for p in inputs]
    if not inputs:
        raise RecordingError("no recordings to merge")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".part")
    schemas: dict[tuple, int] = {}
    channels: dict[tuple, int] = {}
    seq: dict[int, int] = {}
    recent: dict[tuple, tuple[int, str]] = {}
    n = dup = 0
    with open(tmp, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library="rhlf collect")
        for p in inputs:
            for name, data in _metadata(p):
                w.add_metadata(name, data)
        w.add_metadata("collected", {"files": "\n".join(str(p) for p in inputs)})
        for log_time, src, schema, channel, msg in heapq.merge(*(_messages(p) for p in inputs),
                                                               key=lambda m: m[0]):
            # a bus message is the same message whoever received it (its sender, sequence number and time are
            # in its bytes); anything else only when recorded at the same instant
            key = (channel.topic, msg.data) if channel.topic.startswith("/bus/") else \
                (channel.topic, log_time, msg.data)
            seen = recent.get(key)
            if seen is not None and seen[1] != src:     # the twin of another file's message
                dup += 1
                continue
            recent[key] = (log_time, src)
            if len(recent) > 20_000:            # a twin arrives within seconds: forget what is older
                for k in [k for k, (t, _) in recent.items() if t < log_time - DUPLICATE_WINDOW_NS]:
                    del recent[k]
            sid = 0
            if schema is not None:
                skey = (schema.name, schema.encoding, schema.data)
                sid = schemas.get(skey) or schemas.setdefault(skey, w.register_schema(schema.name, schema.encoding,
                                                                                      schema.data))
            ckey = (channel.topic, channel.message_encoding, sid)
            cid = channels.get(ckey)
            if cid is None:
                cid = channels[ckey] = w.register_channel(channel.topic, channel.message_encoding, sid)
                seq[cid] = 0
            seq[cid] += 1
            w.add_message(cid, log_time=log_time, data=msg.data, publish_time=msg.publish_time, sequence=seq[cid])
            n += 1
        w.finish()
    tmp.replace(out)
    return MergeResult(out, n, dup)
