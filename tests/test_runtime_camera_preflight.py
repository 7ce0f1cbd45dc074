"""The camera's preflight: the cameras' calibrations present and loadable, every robot's marker seen lately."""
from __future__ import annotations

import math

import pytest

from rhlf.formation.scenario import load_scenario
from rhlf.runtime.bus import InProcessBus, InProcessHub
from rhlf.runtime.camera_preflight import CameraPreflight, calibration_problems
from rhlf.runtime.config import ConfigError, lab_config_from_dict
from rhlf.runtime.emulated import EmulatedTeam, TeamSettings
from rhlf.runtime.server import Fix, GroupServer
from rhlf.vision.calibration import Calibration, MarkerSet, RobotMarker, save_calibration
from rhlf.vision.camera_model import CameraModel

STOP = load_scenario("stop")


class _Clock:
    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def now(self) -> float:
        return self.t


def _markers(*robots: str) -> MarkerSet:
    return MarkerSet("DICT_4X4_50", 0.15, {r: RobotMarker(r, i, 0.25, 0.0) for i, r in enumerate(robots, 1)})


def _calibration(path, robots=("R1", "R2"), floor=True):
    model = CameraModel.looking_down((640, 360), math.radians(90), (0.0, 0.0, 3.0))
    cal = Calibration(model.image_size, model.K, model.dist, model.R if floor else None, model.t if floor else None,
                      _markers(*robots))
    return save_calibration(cal, path)


def _station(tmp_path, **cameras: str) -> str:
    text = "[station]\n" + "".join(f'[cameras.{c}]\ncalibration = "{f}"\nsource = "/dev/video0"\n'
                                   for c, f in cameras.items())
    path = tmp_path / "station.toml"
    path.write_text(text)
    return str(path)


def test_every_cameras_calibration_is_checked_and_each_problem_names_the_camera_and_the_fix(tmp_path):
    _calibration(tmp_path / "c1.toml")
    assert calibration_problems(_station(tmp_path, c1="c1.toml"), ["R1", "R2"], ["c1"]) == []

    (tmp_path / "bad.toml").write_text("[camera]\nimage_size = [640, 360]\n")
    _calibration(tmp_path / "intrinsics.toml", floor=False)
    _calibration(tmp_path / "two.toml", robots=("R1",))
    station = _station(tmp_path, c1="c1.toml", c2="gone.toml", c3="bad.toml", c4="intrinsics.toml", c5="two.toml")
    problems = calibration_problems(station, ["R1", "R2"], ["c1", "c2", "c3", "c4", "c5", "c6"])
    by_camera = {p.split(":")[0]: p for p in problems}
    assert set(by_camera) == {"camera c2", "camera c3", "camera c4", "camera c5", "camera c6"}, problems
    assert f"calibration {tmp_path / 'gone.toml'} missing: copy it to this machine or calibrate it (rhlf camera " \
           "calibrate-intrinsics, then calibrate-floor; docs/camera.md)" in by_camera["camera c2"]
    assert "bad.toml not usable:" in by_camera["camera c3"]
    assert "has no R and t: run 'rhlf camera calibrate-floor' first" in by_camera["camera c4"]
    assert "has no marker for robot R2: add a [markers.robots.R2] table" in by_camera["camera c5"]
    assert "no [cameras.c6] table in" in by_camera["camera c6"] and "remove 'c6' from camera.ids" in by_camera[
        "camera c6"]
    assert "cannot read" in calibration_problems(tmp_path / "nowhere.toml", ["R1"])[0]
    (tmp_path / "broken.toml").write_text("[cameras\n")
    assert "not valid TOML" in calibration_problems(tmp_path / "broken.toml", ["R1"])[0]


def test_the_check_reads_the_files_again_so_a_fixed_calibration_is_seen_without_a_restart(tmp_path):
    mono = _Clock()
    check = CameraPreflight(_station(tmp_path, c1="c1.toml"), ["R1", "R2"], ["c1"], recheck_s=2.0, mono=mono.now)
    assert "missing" in check()[0]
    _calibration(tmp_path / "c1.toml")
    mono.t = 1.0
    assert check(), "kept between checks (the server asks every period)"
    mono.t = 2.5
    assert check() == []


def _server(mono, camera_check=None, camera_ids=()):
    return GroupServer("server", InProcessBus(InProcessHub()), STOP.schedule, mono.now, preflight=True,
                       camera_required=True, camera_check=camera_check, camera_ids=camera_ids,
                       marker_window_s=2.0)


def _marker_problems(server):
    return [p for p in server.preflight_problems() if "marker" in p or p.startswith("camera")]


def test_the_start_waits_for_every_robots_marker_seen_within_the_window(tmp_path):
    mono = _Clock(100.0)
    check = CameraPreflight(_station(tmp_path, c1="c1.toml"), STOP.schedule.robots, mono=mono.now)
    server = _server(mono, check)
    assert any(p.startswith("camera c1: calibration") for p in _marker_problems(server))
    _calibration(tmp_path / "c1.toml")
    mono.t += 2.0
    server.add_fix(Fix("R1", 100.0, 1.0, 0.0, 0.0))
    server.step()
    problems = _marker_problems(server)
    assert problems == ["R2: its marker not seen by the camera on " + server.machine + " yet: put the robot in the "
                        "camera's field of view with its marker uncovered"], problems
    mono.t += 1.0
    server.add_fix(Fix("R2", 103.0, 0.0, 0.0, 0.0))
    server.step()
    assert _marker_problems(server) == []
    mono.t += 1.5
    server.add_fix(Fix("R2", 104.5, 0.0, 0.0, 0.0))
    server.step()
    assert _marker_problems(server) == ["R1: its marker not seen by the camera on " + server.machine + " for 2.5 s "
                                        "(within 2 s before the start): put the robot in the camera's field of view "
                                        "with its marker uncovered"], "seen once is not enough: seen lately"


def test_an_emulated_team_whose_robot_the_camera_does_not_see_does_not_start():
    with EmulatedTeam(STOP, TeamSettings(gains="constant")) as team:
        poll = team.server.camera_poll
        team.server.camera_poll = lambda now: [f for f in poll(now) if f.robot != "R2"]
        with pytest.raises(RuntimeError, match="did not start") as err:
            team.run(3.0, max_start_s=3.0)
        assert "R2: its marker not seen by the camera" in str(err.value)
        assert "R1: its marker" not in str(err.value)
        assert all(v == 0.0 for v, _ in team.emulator.true_velocities().values()), "nothing moved"
        team.server.camera_poll = poll
        team.run(2.0)
        assert team.server.t0 is not None


def test_the_lab_configuration_names_the_camera_workstation(tmp_path):
    base = {"team": {"name": "t"}, "scenario": {"file": "stop"},
            "robots": {"R1": {"port": "socket://127.0.0.1:8101"}, "R2": {"port": "socket://127.0.0.1:8102"}}}
    (tmp_path / "station.toml").write_text("[station]\n")
    cfg = lab_config_from_dict({**base, "camera": {"source": "vision", "ids": ["c1"], "station": "station.toml"}},
                               tmp_path)
    assert cfg.camera.station == str(tmp_path / "station.toml")
    with pytest.raises(ConfigError, match="camera.station: no such file"):
        lab_config_from_dict({**base, "camera": {"source": "udp", "station": "gone.toml"}}, tmp_path)
    with pytest.raises(ConfigError, match="camera.station: only for the udp and vision cameras"):
        lab_config_from_dict({**base, "camera": {"source": "none", "station": "station.toml"}}, tmp_path)
