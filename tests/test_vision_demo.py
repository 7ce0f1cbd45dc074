"""``rhlf demo --camera vision``, one short run: every fix the robots use comes from a rendered image.

Smaller frames than the demo's 1280 × 720 (the same field of view) keep the test short; the benchmark runs the
whole demo."""
import csv
import math

import pytest

pytest.importorskip("cv2")

from rhlf.runtime.demo import paper_experiments, run_experiment  # noqa: E402
from rhlf.runtime.bus import InProcessBus  # noqa: E402
from rhlf.runtime.emulated import CameraSettings, TeamSettings  # noqa: E402


def test_the_demo_runs_on_fixes_from_the_synthetic_cameras(tmp_path):
    seen = {}

    def on_team(team):
        seen["team"] = team
        fixes = seen["fixes"] = []
        observer = InProcessBus(team.hub, team.buses[0].prefix)      # hears every key of the team
        observer.subscribe("fix", fixes.append)

    exp = paper_experiments()[0]
    res = run_experiment(exp, tmp_path, duration_s=3.0, settings=TeamSettings(camera=CameraSettings(kind="vision", image_size=(640, 360))),
                         plots=False, on_team=on_team)
    team, fixes = seen["team"], seen["fixes"]
    assert not res.document["interrupted"] and res.document["lost"] == []
    assert team.server.fixes_sent == 0                       # nothing from the emulated camera's exact poses
    assert team.vision.images > 0 and fixes
    assert {m.sender for m in fixes} <= set(team.vision.ids)
    assert {m.body["robot"] for m in fixes} == {"R1", "R2", "R3"}
    # the robots started (every estimator initialised by a camera fix) and their estimates follow the truth
    with res.log_path.open(newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["state"] == "running"]
    assert rows
    worst = max(math.hypot(float(r["x"]) - float(r["x_true"]), float(r["y"]) - float(r["y_true"])) for r in rows)
    assert worst < 0.02
