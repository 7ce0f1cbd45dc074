"""Any number of robots: six-robot formation trees validated, simulated, and run by ``rhlf demo`` and ``rhlf run``."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from aria_tools.rhlf_cli import main
from rhlf.formation.graph import FormationError
from rhlf.formation.scenario import load_scenario, scenario_from_dict
from rhlf.sim.simulator import simulate

SIX = Path(__file__).resolve().parent / "data" / "six_robots.toml"


def six_doc() -> dict:
    return tomllib.loads(SIX.read_text(encoding="utf-8"))


def test_six_robot_file_loads_with_profiles_and_both_formations():
    sc = load_scenario(SIX)
    assert sc.followers == ("R2", "R3", "R4", "R5", "R6")
    assert sc.profiles["R1"] == "amigo-sh" and sc.profiles["R6"] == "p3dx-sh"
    assert set(sc.formations) == {"wedge", "column"}
    assert sc.schedule.switch_times() == (30.0,)
    shape = sc.formations["column"].nominal_shape()
    assert shape["R6"].x == pytest.approx(-5.0)


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["formations"]["wedge"].update(R2={"kind": "sbos", "leader": "R4", "l": 1.0, "psi_deg": 150.0}),
     "cycle of leaders"),
    (lambda d: d["formations"]["column"].update(R3={"kind": "sbos", "leader": "R1", "l": 2.0, "psi_deg": 180.0},
                                                 R2={"kind": "sbos", "leader": "R3", "l": 1.0, "psi_deg": 0.0}),
     "leader R3 comes after its follower R2"),
    (lambda d: d["formations"]["wedge"].update(R5={"kind": "ssos", "leaders": ["R2", "R9"], "l": [1.0, 1.0],
                                                    "side": "right"}), "R5 follows unknown robot 'R9'"),
    (lambda d: d["schedule"].reverse(), "schedule entries must be in time order"),
    (lambda d: d["formations"]["column"].pop("R6"), "R6 has no relation"),
    (lambda d: d.update(walls=[[0, 0, 1]]), "walls[0] must be [x0, y0, x1, y1]"),
])
def test_six_robot_files_that_cannot_work_are_refused_naming_why(edit, message):
    d = six_doc()
    edit(d)
    with pytest.raises(FormationError, match=message.replace("[", r"\[").replace("]", r"\]")):
        scenario_from_dict(d)


def test_walls_load_in_the_world_frame():
    d = six_doc()
    d["walls"] = [[0.0, 1.5, 10.0, 1.5], [0.0, -1.5, 10.0, -1.5]]
    assert scenario_from_dict(d).walls == ((0.0, 1.5, 10.0, 1.5), (0.0, -1.5, 10.0, -1.5))


def test_six_robots_simulate_and_every_follower_settles_in_both_formations():
    res = simulate(load_scenario(SIX), "fast")
    for name in res.logs:
        e = np.linalg.norm(res.true_errors(name), axis=1)
        t = res.t
        assert e[(t > 20.0) & (t < 30.0)].max() < 0.05, name      # the wedge
        assert e[t > 80.0].max() < 0.05, name                      # the column, after its transition


def test_rhlf_simulate_takes_the_six_robot_file(capsys):
    assert main(["simulate", str(SIX), "--json", "--duration", "10"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert sorted(doc["followers"]) == ["R2", "R3", "R4", "R5", "R6"]


def test_rhlf_demo_runs_a_scenario_file_of_six_emulated_robots(tmp_path, capsys):
    assert main(["demo", "--scenario", str(SIX), "--duration", "6", "--out", str(tmp_path), "--no-plots",
                 "--quiet"]) == 0
    docs = json.loads((tmp_path / "summary.json").read_text())
    assert len(docs) == 1 and docs[0]["scenario"] == "six" and docs[0]["t_end"] == pytest.approx(6.0, abs=0.11)
    assert sorted(docs[0]["followers"]) == ["R2", "R3", "R4", "R5", "R6"]
    assert (tmp_path / "S_six_robots_paper.csv").exists()


def test_rhlf_run_takes_a_six_robot_configuration(tmp_path):
    robots = "".join(f'\n[robots.R{i}]\nport = "emu://R{i}"\n' for i in range(1, 7))
    cfg = tmp_path / "six.toml"
    cfg.write_text(f'''[team]
name = "six"
clock = "virtual"
[scenario]
file = "{SIX.as_posix()}"
gains = "fast"
[camera]
source = "emulated"
[bus]
backend = "inprocess"
{robots}''')
    assert main(["run", str(cfg), "--duration", "5", "--out", str(tmp_path / "out")]) == 0
    docs = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert sorted(docs[0]["followers"]) == ["R2", "R3", "R4", "R5", "R6"]
