"""Valley benchmark: the goals of the ``valley`` scenario (docs/control.md, section 7), in simulation and over
the real protocol (``rhlf demo --only D``: six emulated robots, the emulated camera, agents, group server).

Per run: contacts (walls or robots), the team's switches from the robots' room reports, per follower the time
after the last switch from which ‖e‖ (true poses) stays below 0.05 (goal: <= 20 s), the least gap straight
ahead to a wall and to a teammate's body beyond the stop distance of the speed sent, at each command from the
poses it was decided at (goal: >= 0; docs/control.md section 6), the least clearance between bodies
(simulation), and the wall time. Goals: 0 contacts; every follower within 20 s; never inside the stop distance.

Run: ``python benchmarks/bench_valley.py [--skip-demo]``.
"""
from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from pathlib import Path

from rhlf.control.geometry import BearingFrame, Pose
from rhlf.control.law import tracking_error
from rhlf.formation.desired import RobotState, desired_state
from rhlf.formation.scenario import load_scenario
from rhlf.runtime.bodies import scenario_bodies
from rhlf.runtime.demo import VALLEY
from rhlf.runtime.emulated import EmulatedTeam, TeamSettings
from rhlf.runtime.runlog import RunLog, read_run_csv
from rhlf.sim.simulator import simulate
from rhlf.sim.world import SimWorld

THRESHOLD = 0.05


def settle_after(t: np.ndarray, e: np.ndarray, t_switch: float) -> float | None:
    """Seconds after ``t_switch`` from which e stays below the threshold to the end (None: it never does)."""
    after = t >= t_switch
    bad = np.where(after & (e >= THRESHOLD))[0]
    if not len(bad):
        return 0.0
    if bad[-1] == len(t) - 1:
        return None
    return float(t[bad[-1] + 1] - t_switch)


def simulation() -> None:
    scenario = load_scenario("valley")
    wall0 = time.perf_counter()
    res = simulate(scenario, "fast", bodies=scenario_bodies(scenario))
    wall = time.perf_counter() - wall0
    w = res.world
    t_last = w.switches[-1][0]
    settle = {f: settle_after(res.t, np.linalg.norm(res.true_errors(f), axis=1), t_last) for f in res.logs}
    print(f"simulation ({wall:.0f} s wall): contacts {len(w.contacts)} {w.contacts}; switches {w.switches}")
    print("   settled after the last switch (s): " + ", ".join(f"{f} {v if v is None else round(v, 1)}" for f, v in settle.items()))
    print(f"   least gap ahead to a wall beyond the stop distance: {min(w.stop_margin_m.values()):.3f} m; "
          f"to a teammate: {min(w.teammate_stop_margin_m.values()):.3f} m; least clearance "
          f"{min(w.clearance_m.values()):.3f} m")


def true_errors(schedule, tracks, follower: str, bearing: BearingFrame) -> tuple[np.ndarray, np.ndarray]:
    """(t, ‖e‖) of a follower from the emulator's true poses in a run log, under the schedule in force at the end."""
    tr = tracks[follower]
    out_t, out_e = [], []
    for k, tk in enumerate(tr.t):
        act = schedule.relation_at(follower, max(float(tk), 0.0))
        names = set(act.new.leaders) | set(act.old.leaders if act.old is not None else ())
        states = {}
        for r in names:
            lt = tracks[r]
            i = int(np.clip(np.searchsorted(lt.t, tk), 0, len(lt.t) - 1))
            if abs(lt.t[i] - tk) > 1e-6:
                break
            states[r] = RobotState(Pose(lt["x_true"][i], lt["y_true"][i], lt["theta_true"][i]), lt["v"][i], lt["w"][i])
        else:
            ds = desired_state(act, states, bearing)
            own = Pose(tr["x_true"][k], tr["y_true"][k], tr["theta_true"][k])
            out_t.append(float(tk))
            out_e.append(float(np.linalg.norm(tracking_error(own, ds.pose))))
    return np.asarray(out_t), np.asarray(out_e)


def demo_stop_margins(scenario, tracks, settings: dict) -> tuple[float, float]:
    """Least gaps (m) straight ahead to a wall and to a teammate's body beyond the stop distance of the command
    sent, over every running cycle of every robot of a run log, from the emulator's true poses at the SIP the
    command was decided on (the simulator's measure, docs/control.md section 6)."""
    world = SimWorld(tuple(scenario.walls), scenario_bodies(scenario))
    at = {r: {round(float(t), 3): k for k, t in enumerate(tr.t)} for r, tr in tracks.items()}
    walls = mates = np.inf
    for r, tr in tracks.items():
        for k, tk in enumerate(tr.t):
            v = tr["v_cmd"][k]
            if not np.isfinite(v) or abs(v) <= 0.01 or tr["state"][k] != "running":
                continue
            key = round(float(tk), 3)
            poses = {o: Pose(ot["x_true"][at[o][key]], ot["y_true"][at[o][key]], ot["theta_true"][at[o][key]])
                     for o, ot in tracks.items() if key in at[o]}
            stop = settings[r].stop_distance(v)
            walls = min(walls, world.gap_along(r, poses, v, robots=False) - stop)
            mates = min(mates, world.gap_along(r, poses, v, walls=False) - stop)
    return float(walls), float(mates)


def demo() -> None:
    scenario = load_scenario("valley")
    with tempfile.TemporaryDirectory() as out:
        csv_path = Path(out) / "D.csv"
        wall0 = time.perf_counter()
        with RunLog(csv_path) as runlog, EmulatedTeam(scenario, TeamSettings(gains=VALLEY.gains), runlog) as team:
            team.run()
            schedule = team.server.schedule
            switches = list(team.server.narrow.switches)
            contacts = [(round(c.t, 1), c.robot, c.other) for c in team.emulator.world.contact_log]
            episodes = sum(len(a.guard.layer.episodes) for a in team.agents.values())
            settings = {r: a.guard.layer.settings for r, a in team.agents.items()}
        wall = time.perf_counter() - wall0
        tracks = read_run_csv(csv_path)
    print(f"demo D ({wall:.0f} s wall): contacts {len(contacts)} {contacts}; switches {switches}")
    t_last = switches[-1][0] if switches else 0.0
    settle = {}
    for f in scenario.followers:
        t, e = true_errors(schedule, tracks, f, scenario.bearing)
        settle[f] = settle_after(t, e, t_last)
    print("   settled after the last switch (s): " + ", ".join(f"{f} {v if v is None else round(v, 1)}" for f, v in settle.items()))
    walls, mates = demo_stop_margins(scenario, tracks, settings)
    print(f"   least gap ahead beyond the stop distance (true poses): to a wall {walls:.3f} m; to a teammate "
          f"{mates:.3f} m; safety-layer episodes: {episodes}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--skip-demo", action="store_true", help="the simulation only")
    args = ap.parse_args()
    simulation()
    if not args.skip_demo:
        demo()


if __name__ == "__main__":
    main()
