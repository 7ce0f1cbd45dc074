"""A recording's run metadata: code version, configuration (file and hash), calibration files, seeds, scenario.

Written as the MCAP metadata record ``run`` (text values; lists and tables as JSON); each robot's own record
``robot/NAME`` (name, role, type, subtype, serial number) is added by the recording when its agent first
reports. :func:`scenario_of` loads the scenario back for figures.
"""
from __future__ import annotations

import hashlib
import json
import socket
import tempfile
from pathlib import Path
from typing import Mapping

from rhlf.formation.scenario import Scenario, load_scenario

from rhlf.runtime.version import code_version


def _scenario_fields(scenario_ref: str) -> dict[str, str]:
    """The scenario's name or file, and a file's text (so a recording's figures need not the file)."""
    out = {"scenario": str(scenario_ref)}
    p = Path(str(scenario_ref))
    if p.suffix == ".toml" and p.is_file():
        out["scenario_text"] = p.read_text(encoding="utf-8")
    return out


def run_metadata(process: str, scenario_ref: str, gains: str, bearing: str, dt: float, title: str = "",
                 config_path: str | Path | None = None, config_hash: str = "", seeds: Mapping[str, int] | None = None,
                 calibration_dirs: Mapping[str, str | Path] | None = None, leader: str = "program",
                 extra: Mapping[str, object] | None = None) -> dict[str, object]:
    """The ``run`` metadata record of one process of a run (``process``: e.g. ``all``, ``server``, ``agent R2``,
    ``demo A``). ``leader``: the group leader's source (``program``, ``file``, ``teleop``)."""
    out: dict[str, object] = {"process": process, "machine": socket.gethostname(), "code_version": code_version(),
                              "gains": gains, "bearing": bearing, "dt": repr(float(dt)), "title": title,
                              "leader": leader, "seeds": dict(seeds or {}), **_scenario_fields(scenario_ref)}
    if config_path:
        p = Path(config_path)
        out["config_file"] = str(p)
        if p.is_file():
            data = p.read_bytes()
            out["config"] = data.decode("utf-8", "replace")
            out["config_hash"] = config_hash or hashlib.sha256(data).hexdigest()
    files: dict[str, str] = {}
    for robot, d in (calibration_dirs or {}).items():
        for f in sorted(Path(d).glob("*")) if Path(d).is_dir() else []:
            if f.is_file() and f.stat().st_size < 256 * 1024:
                files[f"{robot}:{f.name}"] = f.read_text(encoding="utf-8", errors="replace")
    out["calibration_files"] = files
    out.update(extra or {})
    return out


def scenario_of(meta: Mapping[str, str]) -> Scenario:
    """The scenario a recording's ``run`` metadata names (from its file's text when it was a file)."""
    text = meta.get("scenario_text")
    if text:
        with tempfile.TemporaryDirectory() as d:
            p = Path(d) / Path(meta.get("scenario", "scenario.toml")).name
            p.write_text(text, encoding="utf-8")
            return load_scenario(str(p))
    name = meta.get("scenario")
    if not name:
        raise ValueError("the recording names no scenario (no 'run' metadata)")
    return load_scenario(name)


def decoded(meta: Mapping[str, str], key: str, default=None):
    """A JSON-valued field of a metadata record (seeds, calibration files), or ``default``."""
    try:
        return json.loads(meta[key])
    except (KeyError, ValueError):
        return default
