"""``rhlf demo``: the paper's three experiments end to end on emulated robots over the real protocol.

Experiments (Section 3.2 initial poses; scenarios ``switch`` and ``backwards`` of ``rhlf/formation/scenarios``):

====  ===========  ======================================================================================
A     switch       collateral -> sequential formation, constant gains k_x = 0.1, k_θ = 0.3 (Figs. 9-11)
B     switch       the same with receding-horizon gains (Figs. 12-14)
C     backwards    the formation driving backwards with receding-horizon gains (Figs. 15-18)
D     valley       six robots through a valley (Fig. 1): triangle -> column -> triangle, ``fast`` gains; opt-in
====  ===========  ======================================================================================

"Receding-horizon gains" is the ``paper`` mode (Section 2.4 as printed) unless ``rh_mode="fast"``.
Each experiment is an :class:`~rhlf.runtime.emulated.EmulatedTeam`: an emulated AmigoBot leader and two
emulated P3-DX followers, each on its own emulated serial link through the ARCOS protocol, the emulated
ceiling camera, the estimators, the team bus and the group server, in virtual time in lock-step.

Output folder: one CSV log per experiment (``A_switch_constant.csv``, written as the run goes and flushed
every second), its MCAP recording (``A_switch_constant.mcap``, docs/recording.md; with the ``record`` extra),
``summary.json`` (a list of one document per experiment, the shape of ``rhlf simulate --json``
plus the run's own fields; see :mod:`rhlf.runtime.report`), and PNG figures when matplotlib is installed.
"""
from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, TextIO

from rhlf.formation.scenario import load_scenario

from .emulated import CameraSettings, EmulatedTeam, TeamSettings
from .recorder import closing_recording, open_recording, run_metadata
from .plots import PLOT_HINT, plot_run, plotting_available
from .report import run_document, summary_table
from .runlog import RunLog, read_run_csv

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Experiment:
    """One run of the demo: a key (A, B, C), a scenario name, a gain mode and a title."""

    key: str
    scenario: str
    gains: str
    title: str

    @property
    def stem(self) -> str:
        """File name stem of its outputs (a scenario file by its name without the folder and suffix)."""
        return f"{self.key}_{Path(self.scenario).stem}_{self.gains}"


def scenario_experiment(path: str | Path, gains: str = "paper") -> Experiment:
    """A scenario file (any number of robots) as the demo's one experiment, key ``S``."""
    scenario = load_scenario(path)
    return Experiment("S", str(path), gains, f"S: {scenario.name} ({len(scenario.robots)} robots), {gains} gains")


#: Experiment D (opt-in: ``rhlf demo --only D``): the paper's Fig. 1, six robots through the ``valley``.
VALLEY = Experiment("D", "valley", "fast", "D: six robots through a valley, triangle -> column -> triangle (fast)")


def paper_experiments(rh_mode: str = "paper") -> list[Experiment]:
    """The three experiments of the paper, with ``rh_mode`` (``paper`` or ``fast``) for B and C."""
    if rh_mode not in ("paper", "fast"):
        raise ValueError(f"receding-horizon mode must be 'paper' or 'fast', got {rh_mode!r}")
    return [Experiment("A", "switch", "constant", "A: collateral -> sequential, constant gains"),
            Experiment("B", "switch", rh_mode, f"B: collateral -> sequential, RH gains ({rh_mode})"),
            Experiment("C", "backwards", rh_mode, f"C: formation backwards, RH gains ({rh_mode})")]


@dataclass
class ExperimentResult:
    """An experiment's document, its log file, figures and wall time (s)."""

    experiment: Experiment
    document: dict
    log_path: Path
    figures: list[Path] = field(default_factory=list)
    wall_s: float = 0.0
    recording: Path | None = None
    """Its MCAP recording (None without the ``record`` extra)."""


class Progress:
    """Progress lines on a stream: one per ``every_s`` of schedule time, overwritten in place on a terminal."""

    def __init__(self, stream: TextIO | None = None, every_s: float = 10.0) -> None:
        self.stream = stream
        self.every_s = every_s
        self._next = 0.0
        self._tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())

    def __call__(self, label: str, team: EmulatedTeam, t: float, duration: float) -> None:
        if self.stream is None or (t < self._next and t < duration - 1e-9):
            return
        self._next = t + self.every_s
        errs = []
        for name in team.scenario.followers:
            a = team.agents[name]
            errs.append(f"{name} {a.state}")
        bar = int(20 * min(t / duration, 1.0))
        line = f"[{label}] [{'#' * bar}{'.' * (20 - bar)}] t = {t:5.1f}/{duration:.0f} s  " + ", ".join(errs)
        self.stream.write(("\r" + line) if self._tty else (line + "\n"))
        if self._tty and t >= duration - 1e-9:
            self.stream.write("\n")
        self.stream.flush()

    def reset(self) -> None:
        self._next = 0.0


def run_experiment(exp: Experiment, out_dir: str | Path, duration_s: float | None = None,
                   settings: TeamSettings | None = None, progress: Progress | None = None,
                   plots: bool = True, on_team: Callable[[EmulatedTeam], None] | None = None,
                   during: Callable[[EmulatedTeam, float], None] | None = None,
                   record: bool = True) -> ExperimentResult:
    """Run one experiment; ``on_team`` sees the team before it starts, ``during(team, t)`` after every cycle
    (fault injection in tests); ``record``: also write its MCAP recording (when the ``record`` extra is there)."""
    scenario = load_scenario(exp.scenario)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    s = settings or TeamSettings()
    s.gains = exp.gains
    csv_path = out / f"{exp.stem}.csv"
    wall0 = time.perf_counter()
    recording = open_recording(out / f"{exp.stem}.mcap", run_metadata(
        f"demo {exp.key}", exp.scenario, exp.gains, (s.bearing or scenario.bearing).value, scenario.dt, exp.title,
        seeds={"emulator": s.seed, "camera": s.camera.seed})) if record else None
    with closing_recording(recording), RunLog(csv_path) as runlog, \
            EmulatedTeam(scenario, s, runlog, recording=recording) as team:
        if on_team is not None:
            on_team(team)
        if progress is not None:
            progress.reset()

        def report(t: float, d: float) -> None:
            if progress is not None:
                progress(exp.key, team, t, d)
            if during is not None:
                during(team, t)

        outcome = team.run(duration_s, report)
        lost_sips = dict(team.lost_sips)
        world = world_document(team)
    wall = time.perf_counter() - wall0
    tracks = read_run_csv(csv_path)
    bearing = (s.bearing or scenario.bearing).value
    doc = run_document(scenario, exp.gains, bearing, tracks, {
        "experiment": exp.key, "title": exp.title, "wall_time_s": wall, "t_end": outcome.t_end,
        "interrupted": outcome.interrupted, "lost": outcome.lost,
        "events": [[round(t, 3), r, text] for t, r, text in outcome.events], "lost_sips": lost_sips,
        "log": csv_path.name, **world})
    figures: list[Path] = []
    if plots and plotting_available():
        figures = plot_run(scenario, tracks, out, exp.stem, exp.title, s.bearing or scenario.bearing)
    return ExperimentResult(exp, doc, csv_path, figures, wall, recording.path if recording is not None else None)


def world_document(team: EmulatedTeam) -> dict:
    """The run's contacts ([t s, robot, other robot or "wall"], emulator time), the team's narrow-passage switches
    ([schedule time s, formation]) and each robot's safety-layer episodes (their log lines)."""
    doc: dict = {"contacts": [[round(c.t, 3), c.robot, c.other] for c in team.emulator.world.contact_log]}
    narrow = team.server.narrow
    if narrow is not None:
        doc["switches"] = [[round(t, 2), name] for t, name in narrow.switches]
    guarded = {n: a for n, a in team.agents.items() if a.guard is not None}
    if guarded:
        for a in guarded.values():
            a.guard.close()
        doc["avoidance"] = {n: [e.describe() for e in a.guard.layer.episodes] for n, a in guarded.items()}
    return doc


def run_demo(out_dir: str | Path, rh_mode: str = "paper", duration_s: float | None = None,
             keys: str = "ABC", plots: bool = True, stream: TextIO | None = None,
             settings_for: Callable[[Experiment], TeamSettings] | None = None,
             camera: str = "emulated", experiments: list[Experiment] | None = None,
             record_frames_hz: float = 0.0) -> list[ExperimentResult]:
    """Run the experiments named in ``keys`` in order, write ``summary.json`` after each, return the results.

    ``camera``: ``emulated`` (default) or ``vision`` (fixes from synthetic images through the detector,
    :mod:`rhlf.runtime.vision_camera`; ``record_frames_hz`` > 0 also records its frames, that many per second
    per camera); ignored when ``settings_for`` gives the settings. ``experiments``: run these (all of them)
    instead of the paper's."""
    if camera not in ("emulated", "vision"):
        raise ValueError(f"camera must be 'emulated' or 'vision', got {camera!r}")
    if record_frames_hz and camera != "vision":
        raise ValueError("recorded camera frames need the vision camera (the emulated camera makes no images)")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    progress = Progress(stream)
    results: list[ExperimentResult] = []
    chosen = experiments if experiments is not None else [e for e in paper_experiments(rh_mode) + [VALLEY]
                                                          if e.key in keys]
    for exp in chosen:
        settings = settings_for(exp) if settings_for is not None else TeamSettings(camera=CameraSettings(
            kind=camera, record_frames_hz=record_frames_hz))
        results.append(run_experiment(exp, out, duration_s, settings, progress, plots))
        write_summary(out, [r.document for r in results])
        if results[-1].document["interrupted"]:
            raise KeyboardInterrupt
    return results


def write_summary(out_dir: str | Path, documents: list[Mapping]) -> Path:
    """Write ``summary.json`` (a list of documents) atomically."""
    path = Path(out_dir) / "summary.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(list(documents), indent=1) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path


def format_report(results: list[ExperimentResult], out_dir: str | Path, total_wall_s: float) -> str:
    """The table and where the files are."""
    lines = [summary_table([r.document for r in results]), ""]
    lines.append(f"wall time: {total_wall_s:.1f} s (" + ", ".join(f"{r.experiment.key} {r.wall_s:.1f} s"
                                                                  for r in results) + ")")
    lines.append(f"logs and summary.json in {out_dir}")
    if any(r.recording for r in results):
        lines.append(f"recordings: {', '.join(r.recording.name for r in results if r.recording)} "
                     "(docs/recording.md: open them in Lichtblick or Foxglove)")
    if any(r.figures for r in results):
        lines.append(f"figures: {', '.join(sorted({p.name.split('_', 1)[0] + '_*' for r in results for p in r.figures}))}"
                     f" ({sum(len(r.figures) for r in results)} PNG files)")
    elif not plotting_available():
        lines.append(f"no figures: {PLOT_HINT}")
    return "\n".join(lines)
