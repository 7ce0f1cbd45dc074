"""Gain selection: bounds, the paper mode's cost against constant gains, grid versus scipy, fast mode rules."""
import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from rhlf.control.law import Gains, P3DX_LIMITS, arc_step, control_law, lyapunov, saturate, tracking_error
from rhlf.control.gains import (FAST_KTHETA, FAST_KX, FAST_KY, PAPER_CONSTANT, PAPER_KTHETA_BOUNDS, PAPER_KX_BOUNDS,
                        FastGains, GainContext, PaperGains, ScipyPaperGains, make_gain_policy)
from rhlf.control.geometry import Pose
from rhlf.control.predict import SampledCost, paper_costs, sampled_costs
from rhlf.formation.scenario import load_scenario
from rhlf.sim.simulator import simulate

errs = st.tuples(st.floats(-1.5, 1.5), st.floats(-1.5, 1.5), st.floats(-3, 3))
vds = st.floats(-0.3, 0.3)
wds = st.floats(-0.2, 0.2)


@settings(max_examples=60)
@given(errs, vds, wds)
def test_paper_gains_stay_in_bounds_and_never_cost_more_than_constant(e, vd, wd):
    ctx = GainContext(np.array(e), vd, wd)
    d = PaperGains().select(ctx)
    assert PAPER_KX_BOUNDS[0] <= d.gains.k_x <= PAPER_KX_BOUNDS[1]
    assert PAPER_KTHETA_BOUNDS[0] <= d.gains.k_theta <= PAPER_KTHETA_BOUNDS[1]
    assert d.gains.k_x >= 0.01 and d.gains.k_theta >= 0.01          # condition (16): k >= q
    const = paper_costs(e, vd, wd, np.array([PAPER_CONSTANT.k_x]), np.array([PAPER_CONSTANT.k_theta]))[0]
    assert d.predicted_cost <= const + 1e-12


def test_vectorised_and_scipy_selectors_agree_within_one_percent():
    rng = np.random.default_rng(5)
    grid, sp = PaperGains(), ScipyPaperGains()
    for _ in range(25):
        e = rng.uniform([-1, -1, -2], [1, 1, 2])
        ctx = GainContext(e, float(rng.uniform(-0.3, 0.3)), float(rng.uniform(-0.2, 0.2)))
        a, b = grid.select(ctx), sp.select(ctx)
        assert a.predicted_cost <= 1.01 * b.predicted_cost
        assert b.predicted_cost <= 1.01 * a.predicted_cost + 1e-12
        # both report the true cost of the gains they chose
        assert sp.cost(np.array([a.gains.k_x, a.gains.k_theta]), ctx) == pytest.approx(a.predicted_cost)


@settings(max_examples=40)
@given(errs, vds, wds, st.floats(-0.75, 0.75), st.floats(-1.7, 1.7))
def test_fast_gains_come_from_the_candidate_sets(e, vd, wd, vp, wp):
    d = FastGains().select(GainContext(np.array(e), vd, wd, vp, wp))
    assert d.gains.k_x in FAST_KX and d.gains.k_y in FAST_KY and d.gains.k_theta in FAST_KTHETA


def test_sampled_predictor_is_exact_for_the_sampled_plant():
    """Terminal error predicted for one candidate equals a step-by-step simulation with exact arcs."""
    g = Gains(0.8, 1.0, 8.0)
    robot, desired = Pose(-0.3, 0.4, 0.9), Pose(0.0, 0.0, 0.1)
    vd, wd, dt, n = 0.15, 0.05, 0.1, 20
    vp = wp = 0.0
    for _ in range(n):
        v, w = control_law(tracking_error(robot, desired), vd, wd, g)
        v, w, _ = saturate(v, w, vp, wp, dt, P3DX_LIMITS)
        vp, wp = v, w
        robot, desired = arc_step(robot, v, w, dt), arc_step(desired, vd, wd, dt)
    e_true = tracking_error(robot, desired)
    e0 = tracking_error(Pose(-0.3, 0.4, 0.9), Pose(0.0, 0.0, 0.1))
    for i in range(3):
        p = [0.0, 0.0, 0.0]
        p[i] = 1.0
        j = sampled_costs(e0, np.full(n, vd), np.full(n, wd), np.array([g.k_x]), np.array([g.k_y]),
                          np.array([g.k_theta]), dt=dt, limits=P3DX_LIMITS, weights=SampledCost((0, 0, 0), tuple(p)))
        assert j[0] == pytest.approx(e_true[i] ** 2, abs=1e-10)


def test_fast_mode_k_y_changes_never_raise_the_lyapunov_function():
    """At every change of k_y (no relation change in 20 s) V with the new k_y is not above V with the old one
    at that instant, or not above V at the last change (a lower k_y only spends what V has fallen)."""
    res = simulate(load_scenario("switch"), "fast", duration=20.0)
    for log in res.logs.values():
        a = log.arrays()
        ky = a["gains"][:, 2]
        v_ref = None
        changes = 0
        for k in range(len(ky)):
            if k == 0 or ky[k] != ky[k - 1]:
                v_new = lyapunov(a["e"][k], ky[k])
                if v_ref is not None:
                    assert v_new <= max(lyapunov(a["e"][k], ky[k - 1]), v_ref) + 1e-12
                    changes += 1
                v_ref = v_new
        assert changes >= 1                         # the receding horizon does retune k_y


def test_fast_leader_prediction_extrapolates_desired_motion():
    ctx = GainContext(np.zeros(3), 0.1, 0.0, vd_rate=0.2, dt=0.1)
    vd, wd = FastGains(horizon_s=1.0).desired_sequence(ctx)
    assert vd[0] == pytest.approx(0.11) and vd[-1] == pytest.approx(0.29)
    vd, _ = FastGains(horizon_s=1.0, predict_leader=False).desired_sequence(ctx)
    assert np.all(vd == 0.1)


def test_unknown_mode_is_rejected():
    with pytest.raises(ValueError, match="unknown gain mode"):
        make_gain_policy("fastest")


def test_cost_to_go_solves_the_lyapunov_equation():
    from scipy.linalg import solve_continuous_lyapunov
    from rhlf.control.predict import cost_to_go
    vd, ky, kt, q = 0.15, 16.0, 1.3, (1.0, 2.0, 0.5)
    a = np.array([[0.0, vd], [-ky * vd, -kt]])
    p = solve_continuous_lyapunov(a.T, -np.diag([q[1], q[2]]))
    for ey, et in [(0.3, 0.0), (0.0, 0.4), (0.2, -0.5)]:
        x = np.array([ey, et])
        assert cost_to_go(0.0, ey, et, 1.0, ky, kt, vd, q) == pytest.approx(x @ p @ x)


def test_team_prediction_rolls_the_group_leader_and_closes_followers():
    from rhlf.formation.desired import RobotState
    from rhlf.control.geometry import BearingFrame
    from rhlf.formation.team import desired_path, predict_team
    s = load_scenario("switch")
    states = {r: RobotState(p, 0.15 if r == "R1" else 0.0, 0.0) for r, p in s.robots.items()}
    pred = predict_team(s.schedule, 0.0, states, ("R1", "R2"), 30, 0.1, BearingFrame.LEADER, P3DX_LIMITS)
    r1 = pred["R1"][-1].pose
    assert (r1.x, r1.y) == pytest.approx((0.5 + 0.45, 1.5))            # 3 s at 0.15 m/s
    e_start = tracking_error(pred["R2"][0].pose, Pose(0.5, 2.5, 0.0))
    e_end = tracking_error(pred["R2"][-1].pose, Pose(r1.x, r1.y + 1.0, 0.0))
    assert np.linalg.norm(e_end) < 0.5 * np.linalg.norm(e_start)       # the predicted R2 closes in
    vd, wd, inc = desired_path(s.schedule, "R3", 0.0, pred, 30, 0.1, BearingFrame.LEADER)
    assert vd.shape == wd.shape == (30,) and inc.shape == (30, 3)


def test_noise_covariance_matches_the_discrete_lyapunov_solution():
    from scipy.linalg import solve_discrete_lyapunov
    from rhlf.control.predict import noise_covariance
    kx, ky, kt = np.array([0.4, 1.5]), np.array([64.0, 8.0]), np.array([2.0, 1.0])
    cov = noise_covariance(kx, ky, kt, 0.15, 0.1, 0.02, 0.037)
    for i in range(2):
        f = np.array([[0, 0.15], [-ky[i] * 0.15, -kt[i]]]) * 0.1
        a = np.eye(2) + f + f @ f / 2
        b = np.array([[0, 0], [-ky[i] * 0.15 * 0.1, -kt[i] * 0.1]])
        p = solve_discrete_lyapunov(a, b @ np.diag([0.02 ** 2, 0.037 ** 2]) @ b.T)
        assert cov[i, 1:] == pytest.approx(np.diag(p), rel=1e-9)
        assert cov[i, 0] == pytest.approx((kx[i] * 0.1 * 0.02) ** 2 / (1 - (1 - kx[i] * 0.1) ** 2))


def test_noise_aware_fast_mode_lowers_gains_near_the_formation():
    quiet = GainContext(np.array([0.005, -0.004, 0.01]), 0.15, 0.0, 0.15, 0.0)
    far = GainContext(np.array([0.3, 0.4, -0.5]), 0.15, 0.0, 0.15, 0.0)
    plain, aware = FastGains(), FastGains(error_noise=(0.02, 0.037))
    g_plain, g_aware = plain.select(quiet).gains, aware.select(quiet).gains
    assert g_aware.k_y * 0.15 + g_aware.k_theta < g_plain.k_y * 0.15 + g_plain.k_theta
    assert FastGains(error_noise=(0.02, 0.037)).select(far).gains.k_y >= 4.0    # far away it still pushes


def test_noise_aware_fast_mode_removes_a_large_heading_error_as_without_noise():
    """A heading error ten times the noise (R3 of switch, 7 s into a noisy run, the noise from the poses'
    covariances) is removed with the gains the noise-free design picks; weighing the stationary noise cost in
    full there kept k_y 2, k_θ 0.5 and left e_θ to decay over seconds. Near the formation the noise still
    decides."""
    noise = (0.032, 0.037)
    far = GainContext(np.array([0.017, 0.070, -0.241]), 0.15, 0.0, 0.15, 0.0, error_noise=noise)
    near = GainContext(np.array([0.005, 0.01, 0.01]), 0.15, 0.0, 0.15, 0.0, error_noise=noise)
    free = FastGains().select(dataclasses.replace(far, error_noise=None)).gains
    assert FastGains().select(far).gains == free
    assert FastGains(noise_transient=False).select(far).gains.k_y <= 2.0
    assert FastGains().select(near).gains.k_y <= 2.0
    # a configured noise is for raw estimates, whose measured error is too noisy to judge its size: in full
    raw = dataclasses.replace(far, error_noise=None)
    assert FastGains(error_noise=noise).select(raw).gains == FastGains(noise_transient=False).select(far).gains
