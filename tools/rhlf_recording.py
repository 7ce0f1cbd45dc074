"""What the recording subcommands share: the check that the ``record`` extra is there, and reading errors."""
from __future__ import annotations

from pathlib import Path

from .exits import RuntimeFailure, UsageError


def require_record_extra() -> None:
    """Raise a usage error naming the install line when the ``record`` extra is missing."""
    from rhlf.recording import RECORD_HINT, recording_available
    if not recording_available():
        raise UsageError(RECORD_HINT)


def recording_path(path: str) -> Path:
    """The recording file given on the command line (it must exist and be MCAP)."""
    from rhlf.recording.reader import is_recording
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"no recording {p}: give an .mcap file written by a run")
    if not is_recording(p):
        raise UsageError(f"{p} is not an MCAP recording")
    return p


def reading(fn):
    """Run ``fn()``, turning a recording that cannot be read into a runtime failure naming it."""
    from rhlf.recording.reader import RecordingError
    try:
        return fn()
    except RecordingError as exc:
        raise RuntimeFailure(str(exc)) from exc
