"""The group server's camera preflight: every camera's calibration present and loadable, before anything moves.

When the lab configuration names the camera workstation's configuration (``[camera] station``, the file
``rhlf camera run`` reads; see ``docs/camera.md``), the server checks, before the start (and again every
``recheck_s``, so that a fixed file is seen without a restart), that

* every camera of ``camera.ids`` has its ``[cameras.ID]`` table,
* every camera's calibration file is there, loads, has its floor pose (``R``, ``t``) and markers,
* the markers include every robot of the team.

Each problem names the camera (and the robot) and the fix. Whether each robot's marker has been seen
lately is the server's own check (:meth:`rhlf.runtime.server.GroupServer.preflight_problems`).
"""
from __future__ import annotations

import sys
import threading
import time
from pathlib import Path
from typing import Callable, Iterable, Mapping

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from rhlf.vision.calibration import CalibrationError, load_calibration

__all__ = ["CameraPreflight", "calibration_problems"]

_CALIBRATE = "calibrate it (rhlf camera calibrate-intrinsics, then calibrate-floor; docs/camera.md)"


def _camera_problems(name: str, table: object, base: Path, robots: Iterable[str]) -> list[str]:
    """The problems of one ``[cameras.NAME]`` table of the workstation configuration."""
    if not isinstance(table, Mapping) or not isinstance(table.get("calibration"), str):
        return [f"camera {name}: no calibration file named in its [cameras.{name}] table: add "
                f"calibration = \"{name}.toml\" and {_CALIBRATE}"]
    path = Path(table["calibration"]).expanduser()
    path = path if path.is_absolute() else base / path
    if not path.is_file():
        return [f"camera {name}: calibration {path} missing: copy it to this machine or {_CALIBRATE}"]
    try:
        cal = load_calibration(path)
        cal.model()
        markers = cal.require_markers()
    except (CalibrationError, OSError, ValueError) as exc:
        return [f"camera {name}: calibration {path} not usable: {exc}"]
    return [f"camera {name}: calibration {path} has no marker for robot {r}: add a [markers.robots.{r}] table "
            "(docs/camera.md)" for r in robots if r not in markers.robots]


def calibration_problems(station: str | Path, robots: Iterable[str], camera_ids: Iterable[str] = ()) -> list[str]:
    """Every problem of the camera workstation configuration ``station`` for a team of ``robots`` (names) whose
    lab configuration expects the cameras ``camera_ids`` (empty: whatever the file names); see the module
    docstring. Empty when every camera is ready."""
    p = Path(station)
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        return [f"camera workstation configuration {p}: cannot read: {exc.strerror or exc}: copy it to this "
                "machine or fix camera.station in the lab configuration"]
    except tomllib.TOMLDecodeError as exc:
        return [f"camera workstation configuration {p}: not valid TOML: {exc}"]
    cameras = doc.get("cameras")
    if not isinstance(cameras, Mapping) or not cameras:
        return [f"camera workstation configuration {p}: no [cameras.ID] table: add one per camera (docs/camera.md)"]
    robots = list(robots)
    out = [f"camera {c}: no [cameras.{c}] table in {p}: add it (docs/camera.md), or remove {c!r} from camera.ids"
           for c in camera_ids if c not in cameras]
    for name in sorted(cameras):
        if not camera_ids or name in camera_ids:
            out.extend(_camera_problems(name, cameras[name], p.parent, robots))
    return out


class CameraPreflight:
    """:func:`calibration_problems` as the group server's ``camera_check``: the files are read again at most
    every ``recheck_s`` (s of ``mono``), the answer kept in between (the server asks every period)."""

    def __init__(self, station: str | Path, robots: Iterable[str], camera_ids: Iterable[str] = (),
                 recheck_s: float = 2.0, mono: Callable[[], float] = time.monotonic) -> None:
        self.station = station
        self.robots = tuple(robots)
        self.camera_ids = tuple(camera_ids)
        self.recheck_s = recheck_s
        self.mono = mono
        self._lock = threading.Lock()
        self._checked: tuple[float, list[str]] | None = None

    def __call__(self) -> list[str]:
        now = self.mono()
        with self._lock:
            if self._checked is None or now - self._checked[0] >= self.recheck_s:
                self._checked = (now, calibration_problems(self.station, self.robots, self.camera_ids))
            return list(self._checked[1])
