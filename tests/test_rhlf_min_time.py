"""The minimum-time yardstick of the benchmarks: its model is the simulator's, and its figure a verified run."""
from __future__ import annotations

import dataclasses

import numpy as np

from rhlf.control.geometry import Pose
from rhlf.formation.desired import RobotState
from rhlf.formation.scenario import load_scenario
from rhlf.sim.min_time import PhaseProblem, min_time_phase, scaled_accelerations
from rhlf.sim.simulator import simulate


def _short_backwards():
    s = load_scenario("backwards")
    return dataclasses.replace(s, phases=(dataclasses.replace(s.phases[0], t1=10.0),), duration=10.0)


def test_the_roll_out_reproduces_the_simulator_and_verify_its_settling():
    s = _short_backwards()
    fast = simulate(s, "fast")
    start = {r: RobotState(Pose(*fast.poses[r][0])) for r in s.robots}
    prob = PhaseProblem(s, 0.0, 10.0, start, block=1)
    n = 80
    u = scaled_accelerations(prob, {f: fast.commands[f] for f in s.followers}, n)
    e2 = prob.rollout(u[None], n)[0]
    for i, f in enumerate(s.followers):
        assert np.allclose(np.sqrt(e2[i]), np.linalg.norm(np.asarray(fast.logs[f].e)[:n + 1], axis=1), atol=1e-9)
    worst = max(m.phases[0].t_e for m in fast.metrics().values())
    assert prob.verify({f: np.zeros((0, 2)) for f in s.followers}) == worst    # feedback only: the fast run


def test_the_estimate_is_a_verified_sequence_no_slower_than_feedback():
    s = _short_backwards()
    fast = simulate(s, "fast")
    upper = max(m.phases[0].t_e for m in fast.metrics().values())
    prob = PhaseProblem(s, 0.0, 10.0, {r: RobotState(Pose(*fast.poses[r][0])) for r in s.robots})
    r = min_time_phase(prob, "backwards", upper_s=upper, warm={f: fast.commands[f] for f in s.followers}, starts=1,
                       maxiter=100, budget_s=30.0)
    assert r.tried and r.tried[0][1]                 # from the feedback run's commands, a little faster is found
    assert r.t_settle is not None and r.t_settle < upper
