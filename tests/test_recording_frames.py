"""Camera frames in recordings, only when asked and at the rate asked: ``rhlf demo --camera vision --record-frames
HZ`` (the synthetic cameras' renderings) and ``rhlf camera run --record FILE --record-frames HZ`` (the workstation's
frames), as JPEG ``foxglove.CompressedImage`` on ``/camera/ID/image`` at the image's capture time in team time."""
from __future__ import annotations

import base64
import math

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")
pytest.importorskip("mcap")

from aria_tools.rhlf_cli import main  # noqa: E402
from rhlf.recording import reader  # noqa: E402
from rhlf.recording.schemas import SCHEMAS  # noqa: E402
from rhlf.runtime.demo import paper_experiments, run_experiment  # noqa: E402
from rhlf.runtime.emulated import CameraSettings, TeamSettings  # noqa: E402
from rhlf.vision.calibration import Calibration, MarkerSet, RobotMarker, save_calibration  # noqa: E402
from rhlf.vision.camera_model import CameraModel  # noqa: E402
from rhlf.vision.render import SyntheticCamera, robot_bodies  # noqa: E402
from rhlf.vision.sources import Frame, write_image_folder  # noqa: E402

SMALL = (640, 360)


def _frames(path) -> dict[str, list[reader.Item]]:
    out: dict[str, list[reader.Item]] = {}
    for it in reader.messages(path):
        if it.topic.startswith("/camera/"):
            out.setdefault(it.topic, []).append(it)
    return out


def _decoded(item: reader.Item) -> np.ndarray:
    assert item.schema == "foxglove.CompressedImage" and item.message["format"] == "jpeg"
    image = cv2.imdecode(np.frombuffer(base64.b64decode(item.message["data"]), np.uint8), cv2.IMREAD_UNCHANGED)
    assert image is not None, f"{item.topic}: a frame that does not decode"
    return image


def _demo(tmp_path, frames_hz: float):
    seen = {}
    settings = TeamSettings(camera=CameraSettings(kind="vision", image_size=SMALL, record_frames_hz=frames_hz))
    res = run_experiment(paper_experiments()[0], tmp_path, duration_s=2.0, settings=settings, plots=False,
                         on_team=lambda team: seen.setdefault("team", team))
    return res, seen["team"]


def test_the_demos_vision_camera_records_its_frames_at_the_rate_asked(tmp_path):
    jsonschema = pytest.importorskip("jsonschema")
    res, team = _demo(tmp_path, 2.0)
    frames = _frames(res.recording)
    rendered = {f"/camera/{cid}/image": cam.frames for cid, cam in team.vision._cameras.items()}
    assert set(frames) == set(rendered) and frames
    for topic, items in frames.items():
        # the cameras render at 5 Hz: two frames of five are kept, evenly (0.4 or 0.6 s apart, 2 Hz on average)
        assert abs(len(items) - 0.4 * rendered[topic]) <= 1, (topic, len(items), rendered[topic])
        gaps = np.diff([it.t for it in items])
        assert gaps.min() >= 0.4 - 1e-6 and gaps.max() <= 0.6 + 1e-6, (topic, gaps)
        for it in items:
            assert _decoded(it).shape[:2] == (SMALL[1], SMALL[0])
            jsonschema.validate(it.message, SCHEMAS["foxglove.CompressedImage"])
            stamp = it.message["timestamp"]
            assert stamp["sec"] + stamp["nsec"] * 1e-9 == pytest.approx(it.t, abs=1e-6)


def test_a_recording_has_no_frames_unless_asked(tmp_path):
    res, team = _demo(tmp_path, 0.0)
    assert team.vision.images > 0 and _frames(res.recording) == {}
    with pytest.raises(ValueError, match="need the vision camera"):
        from rhlf.runtime.demo import run_demo
        run_demo(tmp_path, keys="A", record_frames_hz=1.0)
    assert main(["demo", "--record-frames", "2", "--out", str(tmp_path)]) == 2


MARKERS = MarkerSet("DICT_4X4_50", 0.15, {"R1": RobotMarker("R1", 1, 0.16, 0.05)})


def _station(tmp_path, record_keys: str = "") -> None:
    model = CameraModel.looking_down(SMALL, math.radians(90), (0.0, 0.0, 1.6), dist=(-0.08, 0.015, 0.0, 0.0, 0.0))
    save_calibration(Calibration(model.image_size, model.K, model.dist, model.R, model.t, MARKERS),
                     tmp_path / "cam.toml")
    render = SyntheticCamera(model, "DICT_4X4_50", 0.15)
    # ten frames at 10 Hz, captured at 0.0 ... 0.9 s of the camera's clock, 100 s of team time later
    write_image_folder(tmp_path / "frames", [Frame(render.render(robot_bodies({"R1": (0.1 * k, 0.1, 0.3)}, MARKERS),
                                                                 frame=k), 0.1 * k, k) for k in range(10)])
    (tmp_path / "station.toml").write_text(f"[station]\n{record_keys}[cameras.ceiling-1]\ncalibration = \"cam.toml\"\n"
                                           "source = \"frames\"\ntime_offset_s = 100.0\n")


def test_the_workstation_records_its_frames_at_the_image_times(tmp_path, capsys):
    _station(tmp_path)
    rec = tmp_path / "station.mcap"
    assert main(["camera", "run", str(tmp_path / "station.toml"), "--record", str(rec), "--record-frames", "2"]) == 0
    assert "camera ceiling-1: 10 frames, 10 fixes" in capsys.readouterr().err
    (items,) = _frames(rec).values()
    assert [round(it.t, 6) for it in items] == [100.0, 100.5], "2 Hz of a 10 Hz camera, at the capture times"
    assert all(_decoded(it).shape == (SMALL[1], SMALL[0]) for it in items)
    assert reader.topics(rec)["/bus/fix/ceiling-1"] == 10, "the fixes it sent are in its recording too"
    assert reader.metadata(rec)["run"]["process"] == "camera station"


def test_the_workstations_configuration_asks_for_frames_and_none_by_default(tmp_path, capsys):
    _station(tmp_path, 'record = "cam.mcap"\nrecord_frames_hz = 5.0\n')
    assert main(["camera", "run", str(tmp_path / "station.toml")]) == 0
    (items,) = _frames(tmp_path / "cam.mcap").values()
    assert len(items) == 5
    assert main(["camera", "run", str(tmp_path / "station.toml"), "--record-frames", "0"]) == 0
    assert _frames(tmp_path / "cam.mcap") == {} and reader.topics(tmp_path / "cam.mcap")["/bus/fix/ceiling-1"] == 10
    _station(tmp_path, 'record_frames_hz = 1.0\n')
    assert main(["camera", "run", str(tmp_path / "station.toml")]) == 2
    assert "station.record_frames_hz: needs station.record" in capsys.readouterr().err
