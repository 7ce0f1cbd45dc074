"""Figures and data files from any recording: ``rhlf plot`` and ``rhlf export``.

:func:`plot_recording` draws the paper's figures with :func:`rhlf.runtime.plots.plot_run`, the code ``rhlf demo``
and ``rhlf run`` draw theirs with, from the recording's run-log rows and the scenario its metadata names.
:func:`export_csv` writes those rows as a run log (the columns of :mod:`rhlf.runtime.runlog`; the tracking
errors, poses, gains and commands, SI units); :func:`export_mat` writes them as a MATLAB file
(:func:`scipy.io.savemat`): one struct per robot (a field per column, text columns as cell arrays) and a struct
``run`` of the run's metadata.
"""
from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np

from rhlf.control.geometry import BearingFrame
from rhlf.formation.leader import LeaderProgram
from rhlf.runtime.plots import plot_run
from rhlf.runtime.runlog import COLUMNS, RobotTrack, csv_fields

from . import reader
from .meta import scenario_of


def _tracks(path: str | Path) -> dict[str, RobotTrack]:
    tracks = reader.tracks(path)
    if not tracks:
        raise reader.RecordingError(f"{path}: no control cycles after the start recorded (nothing to plot or export)")
    return tracks


def plot_recording(path: str | Path, out_dir: str | Path, stem: str | None = None) -> list[Path]:
    """Write the four figures of a recorded run (needs the ``plot`` extra); returns their paths."""
    meta = reader.metadata(path).get("run", {})
    scenario = scenario_of(meta)
    bearing = BearingFrame(meta.get("bearing") or scenario.bearing.value)
    leader = LeaderProgram(()) if meta.get("leader") == "teleop" else None
    stem = stem or Path(path).stem
    return plot_run(scenario, _tracks(path), out_dir, stem, meta.get("title") or stem, bearing, leader)


def _rows(tracks: dict[str, RobotTrack]) -> list[dict]:
    rows = []
    for name, tr in tracks.items():
        for i in range(len(tr.t)):
            rows.append({c: tr[c][i] for c in COLUMNS})
    rows.sort(key=lambda r: (r["t"], r["robot"]))
    return rows


def export_csv(path: str | Path, out: str | Path) -> Path:
    """Write the recording's rows as one CSV run log (every robot, in time order); returns its path."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(COLUMNS)
        for row in _rows(_tracks(path)):
            w.writerow(csv_fields({k: (float(v) if isinstance(v, np.floating) else v) for k, v in row.items()}))
    return out


def mat_name(name: str) -> str:
    """A MATLAB identifier for a robot's name (letters, digits, underscores; starting with a letter)."""
    ident = re.sub(r"[^A-Za-z0-9_]", "_", name)
    return ident if ident[:1].isalpha() else f"r_{ident}"


def export_mat(path: str | Path, out: str | Path) -> Path:
    """Write the recording's rows and metadata as a MATLAB file (see the module docstring); returns its path."""
    from scipy.io import savemat
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    doc: dict[str, object] = {}
    for name, tr in _tracks(path).items():
        doc[mat_name(name)] = {c: (np.array(list(tr[c]), dtype=object) if tr[c].dtype == object else tr[c])
                               for c in COLUMNS if c != "robot"} | {"robot": name}
    doc["run"] = {mat_name(k): v for k, v in reader.metadata(path).get("run", {}).items()}
    savemat(out, doc, long_field_names=True, do_compression=True)
    return out
