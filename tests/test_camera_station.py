"""``rhlf camera``: calibration, marker sheets and the workstation run (two cameras, UDP, the team bus)."""
import json
import math
import struct

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from aria_tools.rhlf_cli import main  # noqa: E402
from rhlf.runtime.bus import InProcessBus, InProcessHub  # noqa: E402
from rhlf.runtime.camera_station import FixPublisher, load_station_config, run_station  # noqa: E402
from rhlf.runtime.camera_udp import CameraUdpReceiver  # noqa: E402
from rhlf.runtime.config import ConfigError, lab_config_from_dict  # noqa: E402
from rhlf.runtime.messages import Message, authorised  # noqa: E402
from rhlf.vision.calibrate import BoardSpec  # noqa: E402
from rhlf.vision.calibration import Calibration, MarkerSet, RobotMarker, load_calibration, save_calibration  # noqa: E402
from rhlf.vision.camera_model import CameraModel  # noqa: E402
from rhlf.vision.render import Body, RenderSettings, SyntheticCamera, robot_bodies  # noqa: E402
from rhlf.vision.sources import Frame, write_image_folder, write_video  # noqa: E402

MARKERS = MarkerSet("DICT_4X4_50", 0.15, {"R1": RobotMarker("R1", 1, 0.16, 0.05),
                                          "R2": RobotMarker("R2", 2, 0.25, 0.0)})
SURVEY = {10: (-1.2, -0.6), 11: (1.3, -0.5), 12: (1.1, 0.7), 13: (-0.8, 0.35), 14: (0.1, 0.05)}


def camera_at(x, yaw=0.0):
    return CameraModel.looking_down((640, 360), math.radians(90), (x, 0.0, 1.6), yaw_rad=yaw,
                                    tilt_rad=math.radians(5), dist=(-0.08, 0.015, 0.0, 0.0, 0.0))


def write_calibration(tmp_path, name, model):
    return save_calibration(Calibration(model.image_size, model.K, model.dist, model.R, model.t, MARKERS),
                            tmp_path / f"{name}.toml")


def test_calibration_from_the_command_line(tmp_path, capsys):
    model = camera_at(0.1, 0.25)
    cam = SyntheticCamera(model, "DICT_4X4_50", 0.15, RenderSettings(noise_std=2.0))
    board = BoardSpec("checkerboard", (9, 6), 0.05)
    picture, rng = board.image(40), np.random.default_rng(3)
    (tmp_path / "views").mkdir()
    for k in range(9):
        a, b = rng.uniform(-0.5, 0.5, 2)
        ex = np.array([math.cos(a), math.sin(a), 0.0])
        ey = np.array([math.sin(a) * math.cos(b), -math.cos(a) * math.cos(b), math.sin(b)])
        centre = np.array([rng.uniform(-0.5, 0.6), rng.uniform(-0.2, 0.3), rng.uniform(0.5, 0.8)])
        img = cam.render_board(picture, centre - 0.225 * ex - 0.15 * ey, ex, ey, (0.45, 0.3), frame=k)
        cv2.imwrite(str(tmp_path / "views" / f"v{k}.png"), img)
    assert main(["camera", "calibrate-intrinsics", str(tmp_path / "views"), "--squares", "9x6", "--square-mm", "50",
                 "--out", str(tmp_path / "intr.toml")]) == 0
    assert "reprojection error" in capsys.readouterr().out
    floor = cam.render([Body(x, y, 0.0, i, 0.0, radius_m=0.0) for i, (x, y) in SURVEY.items()])
    cv2.imwrite(str(tmp_path / "floor.png"), floor)
    (tmp_path / "survey.toml").write_text('dictionary = "DICT_4X4_50"\n' + "".join(
        f"[[marker]]\nid = {i}\nx = {x}\ny = {y}\n" for i, (x, y) in SURVEY.items()))
    save_calibration(Calibration(model.image_size, model.K, model.dist, markers=MARKERS), tmp_path / "team.toml")
    assert main(["camera", "calibrate-floor", str(tmp_path / "floor.png"), "--intrinsics", str(tmp_path / "intr.toml"),
                 "--survey", str(tmp_path / "survey.toml"), "--markers", str(tmp_path / "team.toml"),
                 "--out", str(tmp_path / "cam.toml")]) == 0
    out = capsys.readouterr().out
    assert "floor residual" in out and "marker   14 at (0.100, 0.050) m" in out
    cal = load_calibration(tmp_path / "cam.toml")
    assert cal.markers == MARKERS and cal.notes["floor_residual_mm"] < 3.0 and cal.notes["reprojection_error_px"] < 0.5
    assert np.abs(cal.model().centre_m - model.centre_m).max() < 0.02
    # a survey with too few markers: refused, saying what to fix
    (tmp_path / "few.toml").write_text('dictionary = "DICT_4X4_50"\n[[marker]]\nid = 10\nx = 0.0\ny = 0.0\n')
    assert main(["camera", "calibrate-floor", str(tmp_path / "floor.png"), "--intrinsics", str(tmp_path / "intr.toml"),
                 "--survey", str(tmp_path / "few.toml"), "--out", str(tmp_path / "x.toml")]) == 2
    assert "need at least 4" in capsys.readouterr().err


def test_marker_sheets_print_at_their_size(tmp_path, capsys):
    write_calibration(tmp_path, "cam", camera_at(0.0))
    assert main(["camera", "markers", str(tmp_path / "cam.toml"), "--size-mm", "60", "--dpi", "150",
                 "--out", str(tmp_path / "sheet.png")]) == 0
    assert "2 markers (DICT_4X4_50, 60 mm)" in capsys.readouterr().out
    data = (tmp_path / "sheet.png").read_bytes()
    at = data.index(b"pHYs")
    ppm_x, ppm_y, unit = struct.unpack(">IIB", data[at + 4:at + 13])
    assert unit == 1 and ppm_x == ppm_y == round(150 / 0.0254)
    page = cv2.imread(str(tmp_path / "sheet.png"), cv2.IMREAD_GRAYSCALE)
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    corners, ids, _ = det.detectMarkers(page)
    assert sorted(ids.ravel()) == [1, 2]
    sides_mm = [np.linalg.norm(c[0][1] - c[0][0]) / 150 * 25.4 for c in corners]
    assert sides_mm == pytest.approx([60.0, 60.0], abs=0.5)
    pytest.importorskip("matplotlib")
    assert main(["camera", "markers", "--robot", "R7=7", "--size-mm", "150", "--dpi", "72",
                 "--out", str(tmp_path / "s.pdf")]) == 0
    assert (tmp_path / "s.pdf").read_bytes().startswith(b"%PDF")
    assert main(["camera", "markers", "--robot", "R7", "--size-mm", "150", "--out", str(tmp_path / "s.pdf")]) == 2
    assert "--robot must be NAME=ID" in capsys.readouterr().err


def truth(t):
    return {"R1": (0.0 + 0.4 * t, 0.1, 0.2), "R2": (1.9, -0.2, 1.0 + 0.5 * t)}


def test_two_cameras_give_a_fix_each_for_a_robot_both_see(tmp_path, capsys):
    """Camera A (a video) and camera B (an image folder, its clock 5 s behind) overlap around R1."""
    left, right = camera_at(0.0), camera_at(1.2)
    write_calibration(tmp_path, "left", left)
    write_calibration(tmp_path, "right", right)
    render_l = SyntheticCamera(left, "DICT_4X4_50", 0.15)
    render_r = SyntheticCamera(right, "DICT_4X4_50", 0.15)
    speeds = {"R1": (0.4, 0.0), "R2": (0.0, 0.5)}
    times = [0.0, 0.2, 0.4]
    write_video(tmp_path / "left.mkv", [render_l.render(robot_bodies(truth(t), MARKERS, speeds), frame=k)
                                        for k, t in enumerate(times)], 5.0)
    write_image_folder(tmp_path / "right", [Frame(render_r.render(robot_bodies(truth(t), MARKERS, speeds), frame=k),
                                                  t - 5.0, k) for k, t in enumerate(times)])
    (tmp_path / "station.toml").write_text(
        '[station]\nudp = ["127.0.0.1:1"]\n'
        '[cameras.left]\ncalibration = "left.toml"\nsource = "left.mkv"\ntime_offset_s = 100.0\n'
        '[cameras.right]\ncalibration = "right.toml"\nsource = "right"\ntime_offset_s = 105.0\nlatency_s = 0.01\n')
    with CameraUdpReceiver(port=0) as rx:
        text = (tmp_path / "station.toml").read_text().replace("127.0.0.1:1", f"127.0.0.1:{rx.address[1]}")
        (tmp_path / "station.toml").write_text(text)
        assert main(["camera", "run", str(tmp_path / "station.toml"), "--print"]) == 0
        captured = capsys.readouterr()
        lines = [json.loads(x) for x in captured.out.splitlines()]
        assert rx.wait_for(lambda s: s.fixes >= len(lines), 5.0)
    assert "camera left: 3 frames" in captured.err and "camera right: 3 frames" in captured.err
    by = {}
    for d in lines:
        by.setdefault((d["robot"], d["source"]), []).append(d)
    assert sorted(by) == [("R1", "left"), ("R1", "right"), ("R2", "right")]
    for (robot, source), fixes in by.items():
        assert len(fixes) == 3
        for d, t in zip(fixes, times):
            assert d["t_image"] == pytest.approx(100.0 + t - (0.01 if source == "right" else 0.0), abs=1e-6)
            x, y, _ = truth(t)[robot]
            assert math.hypot(d["x"] - x, d["y"] - y) < 0.005, (robot, source, t)


def test_the_workstation_ignores_unknown_and_duplicated_ids_and_counts_them(tmp_path, capsys):
    model = camera_at(0.0)
    write_calibration(tmp_path, "cam", model)
    render = SyntheticCamera(model, "DICT_4X4_50", 0.15)
    # R1, a marker of no robot (17) and two markers with R2's id, in each of 3 frames
    bodies = robot_bodies({"R1": (-0.5, 0.1, 0.3), "R2": (0.3, -0.3, 1.0)}, MARKERS) + [
        Body(0.6, 0.35, -0.5, 17, 0.25), Body(1.0, -0.2, 2.0, 2, 0.25)]
    write_image_folder(tmp_path / "frames", [Frame(render.render(bodies, frame=k), 0.2 * k, k) for k in range(3)])
    with CameraUdpReceiver(port=0) as rx:
        (tmp_path / "station.toml").write_text(
            f'[station]\nudp = ["127.0.0.1:{rx.address[1]}"]\n[cameras.c1]\ncalibration = "cam.toml"\nsource = "frames"\n')
        assert main(["camera", "run", str(tmp_path / "station.toml"), "--print"]) == 0
        captured = capsys.readouterr()
        assert rx.wait_for(lambda s: s.fixes >= 3, 5.0)
    assert [json.loads(x)["robot"] for x in captured.out.splitlines()] == ["R1"] * 3
    assert "camera c1: 3 frames, 3 fixes, unknown ids 17 (3x), 6 duplicated-id detections refused" in captured.err


def test_fixes_on_the_team_bus_come_from_the_camera_and_the_agents_accept_it(tmp_path):
    hub = InProcessHub()
    got = []
    listener = InProcessBus(hub)
    listener.subscribe("fix", got.append)
    write_calibration(tmp_path, "cam", camera_at(0.0))
    render = SyntheticCamera(camera_at(0.0), "DICT_4X4_50", 0.15)
    write_image_folder(tmp_path / "frames", [Frame(render.render(robot_bodies({"R1": (0.2, 0.1, 0.3)}, MARKERS)),
                                                   1.0, 0)])
    (tmp_path / "station.toml").write_text('[cameras.ceiling-1]\ncalibration = "cam.toml"\nsource = "frames"\n')
    publisher = FixPublisher(lambda name: InProcessBus(hub), team_clock=lambda: 42.0)
    stats, errors = run_station(load_station_config(tmp_path / "station.toml"), publisher)
    assert errors == {} and stats["ceiling-1"].fixes == 1
    (msg,) = got
    assert (msg.kind, msg.sender, msg.t) == ("fix", "ceiling-1", 42.0)
    assert msg.body["robot"] == "R1" and msg.body["t_image"] == 1.0
    assert len(msg.body["cov"]) == 3 and msg.body["std_m"] == pytest.approx(math.sqrt(max(
        msg.body["cov"][0][0], msg.body["cov"][1][1])))
    assert authorised(msg, "server", ("ceiling-1",)) is None
    assert "only the group server" in authorised(msg, "server", ("ceiling-2",))
    forged = Message("command", "ceiling-1", 1, 0.0, {"target": "*", "action": "stop"})
    assert "only the group server" in authorised(forged, "server", ("ceiling-1",))


@pytest.mark.parametrize("text, message", [
    ('[cameras.c1]\nsource = "x"\n', r"cameras\.c1\.calibration: missing"),
    ('[cameras.c1]\ncalibration = "cam.toml"\nsource = "x"\nlatency = 1\n', r"cameras\.c1\.latency: unknown key"),
    ('[station]\nudp = ["localhost:99"]\n[cameras.c1]\ncalibration = "cam.toml"\nsource = "x"\n',
     r"station\.udp\[0\]: must be \"IP:port\""),
    ('[station]\n', r"cameras: missing table"),
    ('[cameras.c1]\ncalibration = "intr.toml"\nsource = "x"\n', r"cameras\.c1\.calibration: .*calibrate-floor"),
])
def test_bad_station_configurations_are_named(tmp_path, text, message):
    write_calibration(tmp_path, "cam", camera_at(0.0))
    m = camera_at(0.0)
    save_calibration(Calibration(m.image_size, m.K, m.dist, markers=MARKERS), tmp_path / "intr.toml")
    (tmp_path / "station.toml").write_text(text)
    with pytest.raises(ConfigError, match=message):
        load_station_config(tmp_path / "station.toml")


def test_the_lab_config_names_its_cameras():
    base = {"scenario": {"file": "switch"}, "robots": {n: {"port": f"emu://{n}"} for n in ("R1", "R2", "R3")}}
    cfg = lab_config_from_dict({**base, "camera": {"source": "vision", "ids": ["ceiling-1", "ceiling-2"]}})
    assert cfg.camera.ids == ("ceiling-1", "ceiling-2")
    with pytest.raises(ConfigError, match=r"camera\.ids: camera source vision needs"):
        lab_config_from_dict({**base, "camera": {"source": "vision"}})
    with pytest.raises(ConfigError, match=r"camera\.ids\[0\]: 'R2' is already the id of a robot"):
        lab_config_from_dict({**base, "camera": {"source": "vision", "ids": ["R2"]}})
    with pytest.raises(ConfigError, match=r"camera\.source: camera workstations run in real time"):
        lab_config_from_dict({**base, "team": {"clock": "virtual"}, "camera": {"source": "vision", "ids": ["c"]}})


def test_record_saves_frames_with_their_times(tmp_path, capsys):
    images = [np.full((48, 64), 40 * k, np.uint8) for k in range(6)]
    write_video(tmp_path / "in.mkv", images, 5.0)
    assert main(["camera", "record", str(tmp_path / "in.mkv"), "--out", str(tmp_path / "rec"), "--frames", "2",
                 "--every", "2"]) == 0
    assert "2 frames from" in capsys.readouterr().out
    rows = (tmp_path / "rec" / "times.csv").read_text().split()
    assert rows == ["file,t_s", "frame_000000.png,0.0", "frame_000002.png,0.4"]
    assert cv2.imread(str(tmp_path / "rec" / "frame_000002.png"), cv2.IMREAD_GRAYSCALE)[0, 0] == 80
    assert main(["camera", "record", str(tmp_path / "rec"), "--out", str(tmp_path / "x")]) == 2
    assert "is a folder already" in capsys.readouterr().err
