"""The paper's experiments end to end: emulated robots, real protocol, camera, estimators, bus, server.

Stated tolerance against the in-process simulation (``rhlf.sim.simulator``, exact poses, no protocol), for
constant and `paper` gains: ∫|e|² within 5 %, and the settling of |e| < 0.05 bracketed within 6 s: where one run
settles below 0.05, the other has settled below 0.05 · 1.2 no more than 6 s later. (Where |e| hovers at the
threshold for tens of seconds, as R3's does under constant gains, the last crossing of 0.05 itself moves by more
than that with any change of noise; a 20 % wider band on the other side does not.) What differs between the two: the runtime's errors come from camera-corrected pose
estimates (camera noise 5 mm, 0.5°), commands are rounded to whole mm/s and deg/s by the protocol, the
firmware ramps the wheels at its accelerations, and the leader is an AmigoBot.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from rhlf.runtime.demo import Experiment, paper_experiments, run_demo, run_experiment
from rhlf.runtime.emulated import TeamSettings, unplug
from rhlf.runtime.plots import plotting_available
from rhlf.runtime.runlog import read_run_csv
from rhlf.formation.scenario import load_scenario
from rhlf.sim.metrics import NORM_THRESHOLD, settling_time
from rhlf.sim.simulator import simulate

IE2_TOLERANCE = 0.05
SETTLE_TOLERANCE_S = 6.0
SETTLE_BAND = 1.2


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    results = run_demo(out, "paper", stream=None)
    return out, results


def test_demo_writes_everything(demo):
    out, results = demo
    assert [r.experiment.key for r in results] == ["A", "B", "C"]
    docs = json.loads((out / "summary.json").read_text())
    assert [d["experiment"] for d in docs] == ["A", "B", "C"]
    assert [d["gains"] for d in docs] == ["constant", "paper", "paper"]
    sim_keys = set(simulate(load_scenario("stop"), "constant", duration=1.0).document())
    for d, r in zip(docs, results):
        assert sim_keys <= set(d), "the document has the shape of rhlf simulate --json"
        assert set(d["followers"]) == {"R2", "R3"} and not d["lost"] and not d["interrupted"]
        tracks = read_run_csv(out / d["log"])
        assert set(tracks) == {"R1", "R2", "R3"}
        scenario = load_scenario(d["scenario"])
        assert tracks["R2"].t[-1] == pytest.approx(scenario.duration, abs=1e-6)
        assert np.all(tracks["R2"]["state"] == "running")
        if plotting_available():
            assert len(r.figures) == 4 and all(p.stat().st_size > 10_000 for p in r.figures)


@pytest.mark.parametrize("index", [0, 1, 2])
def test_experiment_matches_in_process_simulation(demo, index):
    out, results = demo
    doc = results[index].document
    scenario = load_scenario(doc["scenario"])
    run = simulate(scenario, doc["gains"])
    sim = run.document()
    tracks = read_run_csv(out / doc["log"])
    for name, got in doc["followers"].items():
        want = sim["followers"][name]
        assert got["ie2"] == pytest.approx(want["ie2"], rel=IE2_TOLERANCE), name
        tr, log = tracks[name], run.logs[name].arrays()
        demo_norm = (tr.t, np.linalg.norm(np.column_stack([tr["e_x"], tr["e_y"], tr["e_theta"]]), axis=1))
        sim_norm = (log["t"], np.linalg.norm(log["e"], axis=1))
        for phase in scenario.phases:
            for (a, b) in ((demo_norm, sim_norm), (sim_norm, demo_norm)):
                strict = settling_time(*a, NORM_THRESHOLD, phase.t0, phase.t1)
                if strict is not None:
                    loose = settling_time(*b, SETTLE_BAND * NORM_THRESHOLD, phase.t0, phase.t1)
                    assert loose is not None and loose <= strict + SETTLE_TOLERANCE_S, (name, phase.name, strict, loose)
        assert got["k_x"] == pytest.approx(want["k_x"], abs=1e-9)
        assert got["k_theta"] == pytest.approx(want["k_theta"], abs=1e-9), (name, got["k_theta"], want["k_theta"])


def test_rh_gains_lower_the_integral_error(demo):
    _, results = demo
    a, b = (r.document["followers"] for r in results[:2])
    for f in ("R2", "R3"):
        assert b[f]["ie2"] < a[f]["ie2"]


def test_the_true_robots_keep_the_formation(demo):
    """Not only the estimates: the emulator's true poses end in the sequential formation."""
    out, results = demo
    tracks = read_run_csv(out / results[1].document["log"])
    r1, r2 = tracks["R1"], tracks["R2"]
    k = np.searchsorted(r1.t, 125.0)
    d = np.hypot(r2["x_true"][k] - r1["x_true"][k], r2["y_true"][k] - r1["y_true"][k])
    assert d == pytest.approx(1.0, abs=0.05)


def _states(tracks, robot, t0, t1):
    tr = tracks[robot]
    sel = (tr.t >= t0) & (tr.t < t1)
    return set(tr["state"][sel])


def test_unplugged_follower_stops_and_is_reported(tmp_path):
    exp = Experiment("F", "switch", "paper", "unplug")
    done = {}

    def during(team, t):
        if t >= 8.0 and "at" not in done:
            unplug(team, "R3")
            done["at"] = t
        done["v3_true"] = team.emulator["R3"].body

    r = run_experiment(exp, tmp_path, duration_s=16.0, plots=False, during=during)
    doc = r.document
    assert doc["lost"] == ["R3"]
    assert any(robot == "R3" and "link lost" in text for _, robot, text in doc["events"])
    body = done["v3_true"]
    assert abs(body.v) < 1e-6 and abs(body.w) < 1e-6, "the firmware watchdog stopped the unplugged robot"
    tracks = read_run_csv(tmp_path / doc["log"])
    assert _states(tracks, "R2", 12.0, 16.0) == {"running"}, "the other follower carries on"


def test_bus_losing_the_leaders_posture_makes_followers_hold_until_a_resume(tmp_path):
    """1.7 s without the leader's postures: longer than the stale limit (0.5 s) and the latch after it (1 s),
    shorter than lost (2 s), each by at least one cycle. The followers hold until the server's resume at 15 s,
    though the postures are back at 11.7 s."""
    exp = Experiment("H", "backwards", "paper", "bus loss")
    seen = {}

    def on_team(team):
        def drop(key, data):
            t0 = team.server.t0
            return key.endswith("/robot/R1/posture") and t0 is not None and 10.0 <= team.clock.now() - t0 < 11.7
        team.hub.drop = drop

    def during(team, t):
        if 11.3 <= t < 11.4:
            seen["v2"] = abs(team.emulator["R2"].body.v)
        if 14.5 <= t < 15.0:
            seen.setdefault("v_held", []).append(max(abs(team.emulator[f].body.v) for f in ("R2", "R3")))
        if t >= 15.0 and "resumed" not in seen:
            seen["resumed"] = team.server.resume()

    r = run_experiment(exp, tmp_path, duration_s=24.0, plots=False, on_team=on_team, during=during)
    tracks = read_run_csv(tmp_path / r.document["log"])
    for f in ("R2", "R3"):
        assert _states(tracks, f, 8.0, 10.0) == {"running"}
        tr = tracks[f]
        first = int(np.argmax(tr["state"] == "holding"))
        back = first + int(np.argmax(tr["state"][first:] == "running"))
        assert 10.4 <= tr.t[first] <= 10.8 and set(tr["state"][first:back]) == {"holding"}
        latched = first + int(np.argmax(["until the group server's resume" in x for x in tr["reason"][first:]]))
        assert tr.t[latched] - tr.t[first] == pytest.approx(1.0, abs=0.15), "latched after LATCH_AFTER_S"
        assert np.all(tr.t[latched:back] == tr.t[latched]), "its schedule time stood still while it was latched"
        reasons = list(tr["reason"][latched:back])
        assert all("posture of leader R1 is" in x and "holding until the group server's resume" in x
                   for x in reasons)
        assert reasons[-1].endswith("(the leaders' postures are back)"), "the hold outlives the fault"
        assert tr.t[back] >= 15.0, "not before the resume"
        assert _states(tracks, f, 15.3, 24.0) == {"running"}, "rejoined the leader's running schedule"
    assert seen["v2"] < 0.01 and max(seen["v_held"]) < 0.01, "a holding follower's robot stands"
    assert seen["resumed"] == [] and r.document["lost"] == []


def test_leader_stopping_stops_the_group(tmp_path):
    exp = Experiment("S", "backwards", "paper", "leader stop")
    seen = {}

    def during(team, t):
        if t >= 6.0 and "closed" not in seen:
            team.agents["R1"].close("operator stopped the leader")
            seen["closed"] = t
        if t >= 9.0:
            seen.setdefault("v", {n: abs(team.emulator[n].body.v) for n in ("R1", "R2", "R3")})

    r = run_experiment(exp, tmp_path, duration_s=10.0, plots=False, during=during)
    assert any(robot == "*" and "group stopped" in text for _, robot, text in r.document["events"])
    assert max(seen["v"].values()) < 1e-3, seen["v"]
    tracks = read_run_csv(tmp_path / r.document["log"])
    for f in ("R2", "R3"):
        assert _states(tracks, f, 7.0, 10.0) <= {"holding", "stopped"}


def test_one_percent_corrupted_bytes_still_converge(tmp_path):
    exp = Experiment("K", "backwards", "paper", "corrupted links")
    settings = TeamSettings(faults={r: "corrupt=0.01" for r in ("R1", "R2", "R3")}, seed=3)
    r = run_experiment(exp, tmp_path, duration_s=60.0, plots=False, settings=settings)
    doc = r.document
    assert sum(doc["lost_sips"].values()) > 100, "the links really lost SIPs"
    sim = simulate(load_scenario("backwards"), "paper", duration=60.0).document()
    for f in ("R2", "R3"):
        assert doc["followers"][f]["phases"][0]["t_e"] is not None, f"{f} converged"
        # with four SIPs in ten lost, R2's ∫|e|² is 1.13-1.15x the exact simulation's: the bound leaves room
        # for that, not for a follower that drifts off
        assert doc["followers"][f]["ie2"] == pytest.approx(sim["followers"][f]["ie2"], rel=0.25)
    assert doc["lost"] == []


def test_interrupt_keeps_the_log_and_reports(tmp_path):
    exp = paper_experiments()[0]

    def during(team, t):
        if t >= 3.0:
            raise KeyboardInterrupt

    r = run_experiment(exp, tmp_path, plots=False, during=during)
    assert r.document["interrupted"]
    tracks = read_run_csv(r.log_path)
    assert 2.9 <= tracks["R2"].t[-1] <= 3.1


def test_fast_mode_matches_its_simulation(tmp_path, caplog):
    """`--gains fast` runs B and C with the noise-aware `fast` design (σ matched to the emulated camera); the
    in-process simulation of the same design (exact poses) is the reference. Backwards: ∫|e|² within 15 % and
    |e| < 0.05 reached within 3 s of the simulation. Switch: its post-switch transient (R3 starts 2.5 m off,
    saturated) depends on details such as the leaders' measured instead of applied velocities, so only: no
    more than 15 % above the simulation's ∫|e|²."""
    from rhlf.formation.follower import FollowerController
    from rhlf.control.gains import FastGains
    from rhlf.runtime.emulated import FAST_ERROR_NOISE

    results = run_demo(tmp_path, "fast", keys="BC", plots=False)
    clamped = [r.getMessage() for r in caplog.records if "clamping" in r.getMessage()]
    assert not clamped, "the controllers saturate at the robots' limits: nothing reaches the client beyond them"
    for r in results:
        doc = r.document
        scenario = load_scenario(doc["scenario"])
        sim = simulate(scenario, "fast", controllers=lambda name, sc, limits, frame: FollowerController(
            name, sc.schedule, FastGains(limits=limits, error_noise=FAST_ERROR_NOISE), limits, frame, sc.dt)).document()
        for f in ("R2", "R3"):
            got, want = doc["followers"][f], sim["followers"][f]
            assert got["ie2"] <= 1.15 * want["ie2"], (doc["experiment"], f)
            if doc["scenario"] == "backwards":
                assert got["ie2"] == pytest.approx(want["ie2"], rel=0.15), f
                assert got["phases"][0]["t_e"] is not None
                assert got["phases"][0]["t_e"] <= want["phases"][0]["t_e"] + 3.0


def test_replugged_follower_stays_stopped_until_resume(tmp_path):
    exp = Experiment("P", "switch", "paper", "replug")
    seen = {}

    def during(team, t):
        if t >= 8.0 and "unplugged" not in seen:
            unplug(team, "R3")
            seen["unplugged"] = t
        if t >= 9.0 and "replugged" not in seen:
            with team.emulator.world.lock:
                team.emulator["R3"].channel.replug()
            seen["replugged"] = t
        if 13.0 <= t < 13.1:
            seen["v_stopped"] = abs(team.emulator["R3"].body.v)
        if t >= 14.0 and "resumed" not in seen:
            team.server.command("resume", "R3")
            seen["resumed"] = t

    r = run_experiment(exp, tmp_path, duration_s=18.0, plots=False, during=during)
    tracks = read_run_csv(tmp_path / r.document["log"])
    r3 = tracks["R3"]
    stopped = int(np.argmax(r3["state"] == "stopped"))
    back = stopped + int(np.argmax(r3["state"][stopped:] == "running"))
    assert back > stopped + 30 and set(r3["state"][stopped:back]) == {"stopped"}, \
        "reconnected, but no motion until resume"
    assert np.all(r3.t[stopped:back] == r3.t[stopped]) and 8.0 <= r3.t[stopped] <= 9.0, \
        "its schedule time stood still while it was stopped"
    assert r3.t[back] >= 14.0 and np.all(np.diff(r3.t) >= 0), "resumed alone, it rejoined the team's schedule"
    assert seen["v_stopped"] < 1e-6
    assert _states(tracks, "R3", 14.3, 18.0) == {"running"}
    texts = [text for _, robot, text in r.document["events"] if robot == "R3"]
    assert any("link lost" in x for x in texts) and "resume command" in texts
