"""The runtime's side of recordings: open one for a process of a run when the ``record`` extra is installed.

The recording itself is :mod:`rhlf.recording` (channels, writer, reader); here only what the run's entry points
(``rhlf demo``, ``rhlf run``) call, so that a run without the extra records nothing and says so once.
"""
from __future__ import annotations

import logging
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Mapping

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

from rhlf.recording import RECORD_HINT, recording_available
from rhlf.recording.meta import run_metadata

log = logging.getLogger(__name__)
_hinted = False


@dataclass
class RecordingOptions:
    """This process's recording options (a process runs one run; ``rhlf run --ros2`` and ``rhlf demo --ros2``
    set them)."""

    ros2: bool = False
    """Also the ROS 2 channels (``nav_msgs/Odometry``, ``geometry_msgs/Twist``, ``sensor_msgs/Range``)."""


#: The options every recording this process opens takes.
options = RecordingOptions()


def open_recording(path: str | Path, metadata: Mapping[str, object], now=lambda: 0.0, ros2: bool | None = None):
    """A :class:`rhlf.recording.tap.RunRecording` writing ``path`` with the ``run`` metadata record, or None
    (logged once) when the ``record`` extra is not installed. ``now``: team time (s); ``ros2``: also the ROS 2
    channels (default: :data:`options`)."""
    global _hinted
    if not recording_available():
        if not _hinted:
            _hinted = True
            log.warning("no MCAP recording: %s", RECORD_HINT)
        return None
    from rhlf.recording.tap import RunRecording
    return RunRecording(path, now, options.ros2 if ros2 is None else ros2, {"run": metadata})


@contextmanager
def closing_recording(recording) -> Iterator[None]:
    """Close ``recording`` (if any) on the way out of the block; its diagnostic log handler is attached to the
    root logger for the block."""
    if recording is None:
        yield
        return
    root = logging.getLogger()
    handler = recording.log_handler()
    root.addHandler(handler)
    try:
        yield
    finally:
        root.removeHandler(handler)
        recording.close()




def lab_metadata(cfg, process: str) -> dict[str, object]:
    """The ``run`` metadata of one process (``all``, ``server``, ``agent R2``) of a lab configuration's run."""
    ref = cfg.scenario.name
    try:                                    # the scenario as the file names it (a path relative to the file)
        r = tomllib.loads(Path(cfg.source).read_text(encoding="utf-8"))["scenario"]["file"]
        p = Path(r).expanduser()
        ref = str(p if p.is_absolute() else Path(cfg.source).parent / p) if p.suffix == ".toml" else r
    except (OSError, KeyError, TypeError, tomllib.TOMLDecodeError):
        pass
    cal = {n: c.directory for n, c in (cfg.calibration or {}).items()}
    return run_metadata(process, ref, cfg.gains, cfg.bearing.value, cfg.scenario.dt,
                        f"{cfg.name}: {cfg.scenario.name}, {cfg.gains} gains", cfg.source or None, cfg.config_hash,
                        seeds={"emulator": cfg.emulator_seed, "camera": cfg.camera.seed}, calibration_dirs=cal,
                        leader=cfg.leader_source, extra={"team": cfg.name})


__all__ = ["RecordingOptions", "closing_recording", "lab_metadata", "open_recording", "options", "run_metadata"]
