"""Reading a recording back: its messages in team-time order, metadata, the run log's tracks, the link captures.

:func:`messages` yields every message (JSON decoded; ROS 2 CDR left as bytes) in ``log_time`` order;
:func:`tracks` gives per robot the :class:`~rhlf.runtime.runlog.RobotTrack` of its ``/NAME/control`` messages
after the start (the run log's rows: what ``rhlf plot`` and ``rhlf export`` use, so figures come from the same
code as ``rhlf demo``'s); :func:`capture_records` turns a robot's ``/NAME/link`` channel back into the
:class:`aria_link.link.CaptureRecord` sequence of a capture file (``aria-replay`` reads either).
A file that is not MCAP, or is cut short, raises :class:`RecordingError` naming it.
"""
from __future__ import annotations

import base64
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from aria_link.link import CaptureRecord

from rhlf.runtime.runlog import COLUMNS, TEXT_COLUMNS, RobotTrack

MCAP_MAGIC = b"\x89MCAP0\r\n"


class RecordingError(ValueError):
    """A recording that cannot be read; the message names the file."""


@dataclass(frozen=True)
class Item:
    """One message: topic, schema name, encoding (``json`` or ``cdr``), team time (s) and the decoded message
    (a dict for JSON, the raw bytes for CDR)."""

    topic: str
    schema: str
    encoding: str
    t: float
    message: object
    data: bytes


def is_recording(path: str | Path) -> bool:
    """True when the file starts with MCAP's magic bytes."""
    try:
        with open(path, "rb") as f:
            return f.read(8) == MCAP_MAGIC
    except OSError:
        return False


def _reader(f, path):
    from mcap.reader import make_reader
    if f.read(8) != MCAP_MAGIC:
        raise RecordingError(f"{path}: not an MCAP recording")
    f.seek(0)
    return make_reader(f)


def messages(path: str | Path, topics: Iterable[str] | None = None, time_order: bool = True) -> Iterator[Item]:
    """Every message of the recording (or of ``topics``), in team-time order (``time_order=False``: in the
    order they were written)."""
    from mcap.exceptions import McapError
    try:
        with open(path, "rb") as f:
            rd = _reader(f, path)
            for schema, channel, msg in rd.iter_messages(topics=list(topics) if topics is not None else None,
                                                         log_time_order=time_order):
                enc = channel.message_encoding
                body = json.loads(msg.data) if enc == "json" else msg.data
                yield Item(channel.topic, schema.name if schema else "", enc, msg.log_time / 1e9, body, msg.data)
    except OSError as exc:
        raise RecordingError(f"cannot read recording {path}: {exc.strerror or exc}") from exc
    except (McapError, EOFError, ValueError) as exc:
        if isinstance(exc, RecordingError):
            raise
        raise RecordingError(f"{path}: unreadable MCAP recording ({exc})") from exc


def metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """The metadata records by name (a repeated name: the first)."""
    out: dict[str, dict[str, str]] = {}
    try:
        with open(path, "rb") as f:
            for m in _reader(f, path).iter_metadata():
                out.setdefault(m.name, dict(m.metadata))
    except OSError as exc:
        raise RecordingError(f"cannot read recording {path}: {exc.strerror or exc}") from exc
    return out


def topics(path: str | Path) -> dict[str, int]:
    """Message count per topic."""
    counts: dict[str, int] = {}
    for it in messages(path):
        counts[it.topic] = counts.get(it.topic, 0) + 1
    return counts


def robots(path: str | Path) -> list[str]:
    """The robots with a ``/NAME/control`` or ``/NAME/link`` channel, in name order."""
    names = set()
    for t in topics(path):
        parts = t.split("/")
        if len(parts) == 3 and parts[2] in ("control", "link"):
            names.add(parts[1])
    return sorted(names)


def tracks(path: str | Path) -> dict[str, RobotTrack]:
    """Per robot its run-log rows after the start (see the module docstring), in team-time order."""
    rows: dict[str, list[dict]] = {}
    for it in messages(path):
        parts = it.topic.split("/")
        if len(parts) == 3 and parts[2] == "control" and it.message.get("t_schedule") is not None:
            m = dict(it.message)
            m["robot"] = parts[1]
            m["t"] = m["t_schedule"]
            rows.setdefault(parts[1], []).append(m)
    out = {}
    for robot, rs in sorted(rows.items()):
        cols: dict[str, np.ndarray] = {}
        for c in COLUMNS:
            if c in TEXT_COLUMNS:
                cols[c] = np.array([r.get(c) or "" for r in rs], dtype=object)
            else:
                cols[c] = np.array([np.nan if r.get(c) is None else float(r[c]) for r in rs])
        out[robot] = RobotTrack(robot, rs[0]["role"], cols)
    return out


def capture_records(path: str | Path, robot: str | None = None) -> tuple[str, list[CaptureRecord]]:
    """``robot``'s link as capture records (link-clock times, exactly as recorded); ``robot`` may be omitted
    when the recording has one link. Returns (robot, records)."""
    links = sorted({it.topic.split("/")[1] for it in messages(path) if it.topic.endswith("/link")
                    and it.topic.count("/") == 2})
    if robot is None:
        if not links:
            raise RecordingError(f"{path}: no robot link recorded")
        if len(links) > 1:
            raise RecordingError(f"{path}: links of {', '.join(links)} recorded; name one")
        robot = links[0]
    elif robot not in links:
        raise RecordingError(f"{path}: no link of robot {robot!r} recorded (links: {', '.join(links) or 'none'})")
    out = []
    for it in messages(path, [f"/{robot}/link"], time_order=False):     # as written: the capture's order
        m = it.message
        kind = m["kind"]
        if kind in ("rx", "tx"):
            out.append(CaptureRecord(float(m["t_link"]), kind, base64.b64decode(m["data"])))
        else:
            out.append(CaptureRecord(float(m["t_link"]), kind, info=m.get("info", "")))
    return robot, out
