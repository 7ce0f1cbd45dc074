"""Estimate noise: pose filtering, desired-posture covariance, the near-singular SSOS fallback and its warning."""
import dataclasses
import math
import re

import numpy as np
import pytest

from rhlf.control.geometry import Pose, Side, ssos_posture
from rhlf.control.law import arc_step
from rhlf.formation.degenerate import SsosGuard, better_leader, effective_angle, sbos_fallback
from rhlf.formation.desired import RobotState, relation_covariance
from rhlf.formation.follower import FollowerController
from rhlf.formation.graph import (ActiveRelation, Formation, NearSingularWarning, Sbos, Schedule, ScheduleEntry, Ssos,
                                  near_singular_spans)
from rhlf.formation.scenario import load_scenario
from rhlf.formation.smoothing import PoseFilter
from rhlf.sim.simulator import simulate

ROBOTS = ("R1", "R2", "R3")
SIGMA = (0.01, math.radians(1.5))
COV = np.diag([SIGMA[0] ** 2, SIGMA[0] ** 2, SIGMA[1] ** 2])


def collateral():
    return Formation("collateral", ROBOTS, "R1", {"R2": Sbos("R2", "R1", 1.0, math.pi / 2),
                                                  "R3": Ssos("R3", ("R1", "R2"), (1.0, 1.9), Side.LEFT)})


def sequential():
    return Formation("sequential", ROBOTS, "R1", {"R2": Sbos("R2", "R1", 1.0, math.pi),
                                                  "R3": Ssos("R3", ("R1", "R2"), (1.9, 1.0), Side.LEFT)})


def column():
    """R3 nearly in line behind R2 behind R1: SSOS circles cross at about 0.6 degrees."""
    return Formation("column", ROBOTS, "R1", {"R2": Sbos("R2", "R1", 1.0, math.pi),
                                              "R3": Ssos("R3", ("R1", "R2"), (2.0, 1.0001), Side.LEFT)})


def noisy(pose, rng, sigma=SIGMA):
    r = rng.standard_normal(3)
    return Pose(pose.x + sigma[0] * r[0], pose.y + sigma[0] * r[1], pose.theta + sigma[1] * r[2])


def test_pose_filter_follows_a_moving_robot_and_cuts_the_noise():
    rng = np.random.default_rng(4)
    f = PoseFilter()
    true, errs_raw, errs, heading_raw, heading = Pose(0.0, 0.0, 0.3), [], [], [], []
    for k in range(400):
        v, w = 0.5, 0.4 * math.sin(0.05 * k)
        if k:
            true = arc_step(true, v, w, 0.1)
        meas = noisy(true, rng)
        est = f.update(0.1 * k, meas, COV, v, w)
        if k > 50:
            errs_raw.append(math.hypot(meas.x - true.x, meas.y - true.y))
            errs.append(math.hypot(est.x - true.x, est.y - true.y))
            heading_raw.append(meas.theta - true.theta)
            heading.append(est.theta - true.theta)
    assert np.sqrt(np.mean(np.square(errs))) < 0.3 * np.sqrt(np.mean(np.square(errs_raw)))
    # the heading most: 1 m away in a leader-frame SBOS relation its noise is a desired posture's position noise
    assert np.sqrt(np.mean(np.square(heading))) < 0.2 * np.sqrt(np.mean(np.square(heading_raw)))
    assert abs(np.mean(errs)) < 0.01            # no lag while it drives and turns


def test_estimate_without_covariance_passes_unchanged():
    f = PoseFilter()
    p = Pose(1.0, 2.0, 0.5)
    assert f.update(0.0, p, None, 0.3, 0.0) == p
    q = Pose(1.2, 2.0, 0.5)
    assert f.update(0.1, q, None, 0.3, 0.0) == q


@pytest.mark.parametrize("formation", [collateral, sequential, column])
def test_ssos_covariance_matches_monte_carlo(formation):
    f = formation()
    shape = f.nominal_shape()
    rel = f.relations["R3"]
    rng = np.random.default_rng(7)
    small = (0.002, 0.01)
    cov = np.diag([small[0] ** 2, small[0] ** 2, small[1] ** 2])
    leaders = {r: RobotState(shape[r], cov=cov) for r in ("R1", "R2")}
    want = relation_covariance(rel, leaders)
    pts = []
    for _ in range(4000):
        j, k = noisy(shape["R1"], rng, small), noisy(shape["R2"], rng, small)
        p = ssos_posture(j, k, rel.l[0], rel.l[1], rel.side).pose
        pts.append((p.x, p.y))
    got = np.cov(np.array(pts).T)
    if effective_angle(rel, leaders) > math.radians(5):
        assert got == pytest.approx(want[:2, :2], rel=0.15, abs=2e-7)
    else:                                       # near tangency the linearisation only bounds the spread
        assert np.trace(got) <= 1.2 * np.trace(want[:2, :2])
        assert np.trace(want[:2, :2]) > 25 * 2 * small[0] ** 2   # far larger than a leader's own


def drive_column(controller, steps=300, seed=5):
    """Leaders in the column formation driving straight at 0.2 m/s, seen with noise; desired-posture speeds."""
    rng = np.random.default_rng(seed)
    speeds, vds = [], []
    prev = None
    shape = column().nominal_shape()
    for k in range(steps):
        t = 0.1 * k
        true = {r: Pose(shape[r].x + 0.2 * t, shape[r].y, 0.0) for r in ROBOTS}
        states = {r: RobotState(noisy(true[r], rng), 0.2, 0.0, cov=COV) for r in ("R1", "R2")}
        cmd = controller.step(t, RobotState(noisy(true["R3"], rng), 0.2, 0.0, cov=COV), states)
        d = cmd.info.desired
        if prev is not None and k > 20:
            speeds.append(math.hypot(d.x - prev.x, d.y - prev.y) / 0.1)
            vds.append(abs(cmd.info.v_d))
        prev = d
    return np.array(speeds), np.array(vds)


def test_near_singular_geometry_keeps_the_desired_posture_rate_bounded_under_noise():
    sched = Schedule.single(column())
    guarded = FollowerController("R3", sched, "constant")
    speeds, vds = drive_column(guarded)
    assert speeds.max() < 0.5 and vds.max() < 0.4           # the leaders drive at 0.2 m/s
    raw = FollowerController("R3", sched, "constant", velocity_std=(1e3, 1e3), guard=SsosGuard(0.0, 1e-9))
    raw_speeds, _ = drive_column(raw)
    assert raw_speeds.max() > 5 * speeds.max()              # what the bare SSOS map makes of the same noise


def _leaders_apart(d):
    """R1 at the origin, R2 d m behind it."""
    return {"R1": RobotState(Pose(0.0, 0.0, 0.0)), "R2": RobotState(Pose(-d, 0.0, 0.0))}


def test_fallback_engages_below_the_enter_angle_and_leaves_only_above_the_exit_angle():
    f = sequential()
    rel = f.relations["R3"]
    guard = SsosGuard(math.radians(10), math.radians(14), blend_s=0.5)
    # leaders' distance d sets the crossing angle of circles 1.9 m and 1.0 m about them
    ds = np.linspace(0.9, 1.2, 3001)
    angles = np.array([math.degrees(effective_angle(rel, _leaders_apart(d))) for d in ds])
    d_for = {want: ds[np.argmin(np.abs(angles - want))] for want in (8, 12, 16)}
    assert all(abs(math.degrees(effective_angle(rel, _leaders_apart(d))) - a) < 0.1 for a, d in d_for.items())
    seq = [12] * 5 + [8] * 10 + [12] * 10 + [16] * 10 + [12] * 5
    engaged, weights = [], []
    for i, a in enumerate(seq):
        out = guard.apply(0.1 * i, ActiveRelation(rel), f, _leaders_apart(d_for[a]))
        engaged.append(guard.engaged)
        weights.append(0.0 if out.new == rel else (1.0 if out.old is None else out.blend))
    assert engaged == [False] * 5 + [True] * 20 + [False] * 15      # 12 deg keeps whatever state it finds
    assert weights[4] == 0.0 and weights[14] == 1.0 and weights[24] == 1.0 and weights[-1] == 0.0
    assert 0.0 < weights[6] < 1.0                                    # blended in, not jumped
    assert guard.fallback_leader is None


def test_fallback_is_sbos_on_the_better_leader_with_the_nominal_place():
    f = sequential()
    fb = sbos_fallback(f, "R3", "R1")
    shape = f.nominal_shape()
    want = shape["R3"]
    lp = shape["R1"]
    b = fb.psi + lp.theta
    assert (lp.x + fb.l * math.cos(b), lp.y + fb.l * math.sin(b)) == pytest.approx((want.x, want.y))
    guard = SsosGuard()
    cov_good, cov_bad = np.diag([1e-4, 1e-4, 1e-5]), np.diag([1e-4, 1e-4, 1e-2])
    leaders = {"R1": RobotState(Pose(0, 0, 0), cov=cov_bad), "R2": RobotState(Pose(-1.0, 0, 0), cov=cov_good)}
    rel = f.relations["R3"]
    tangent = {**leaders, "R2": dataclasses.replace(leaders["R2"], pose=Pose(-0.9, 0.0, 0.0))}
    guard.apply(0.0, ActiveRelation(rel), f, tangent)
    guard.apply(0.1, ActiveRelation(rel), f, tangent)
    assert guard.engaged and guard.fallback_leader == "R2"       # R1's heading is too uncertain at 1.9 m


def test_validation_warns_naming_the_robot_and_the_time_span():
    sched = Schedule((ScheduleEntry(0.0, collateral()), ScheduleEntry(60.0, sequential(), transition_s=10.0)))
    with pytest.warns(NearSingularWarning) as rec:
        notes = sched.validate()
    assert len(notes) == len(rec) >= 1
    m = re.search(r"^R3: SSOS on R1 and R2 is near-singular from (\d+\.\d) s to (\d+\.\d) s", notes[0])
    assert m, notes[0]
    t0, t1 = float(m.group(1)), float(m.group(2))
    assert 60.0 <= t0 < t1 <= 70.0
    spans = near_singular_spans(sched)
    assert all(sp.follower == "R3" for sp in spans)


def test_validation_names_a_formation_that_stays_near_singular():
    sched = Schedule((ScheduleEntry(0.0, collateral()), ScheduleEntry(30.0, column())))
    with pytest.warns(NearSingularWarning, match=r"R3: SSOS on R1 and R2 is near-singular from 30\.0 s on"):
        sched.validate()


def test_instant_switch_between_well_conditioned_formations_is_quiet():
    assert near_singular_spans(load_scenario("switch").schedule) == []


def test_fast_with_estimate_covariance_keeps_the_true_error_small():
    base = load_scenario("switch")
    shape = base.schedule.entries[0].formation.nominal_shape(base.robots["R1"])
    s = dataclasses.replace(base, robots={r: shape[r] for r in base.robots}, duration=30.0)
    res = simulate(s, "fast", pose_noise=SIGMA, seed=3)
    rms = {f: float(np.sqrt(np.mean(np.sum(res.true_errors(f)[res.t > 5] ** 2, axis=1)))) for f in res.logs}
    assert max(rms.values()) < 0.02, rms                 # the unfiltered `fast` design reached 0.035 / 0.050 here


def test_a_leader_far_from_its_own_place_is_not_the_fallback():
    f = sequential()
    rel = f.relations["R3"]
    cov = np.diag([1e-4, 1e-4, 1e-4])
    # R2 (the nearer leader, same covariance) still beside R1 instead of behind it: the circles do not cross
    leaders = {"R1": RobotState(Pose(0, 0, 0), cov=cov), "R2": RobotState(Pose(0.0, 0.5, 0), cov=cov)}
    assert better_leader(rel, leaders, formation=f) == "R1"
    assert better_leader(rel, leaders) == "R2"                   # by variance alone


def test_with_plans_on_noisy_estimates_followers_keep_their_place_before_a_switch():
    """The plans show the switch to sequential 2 s ahead; a follower in its collateral place on noisy estimates
    does not take the next formation's gains early and leave its place (R3 did, to ‖e‖ 0.074, seed 1)."""
    s = load_scenario("switch")
    res = simulate(s, "fast", duration=59.9, pose_noise=SIGMA, seed=1, plans=True)
    late = (res.t > 40.0) & (res.t < 60.0)
    worst = {f: float(np.linalg.norm(res.true_errors(f)[late], axis=1).max()) for f in res.logs}
    assert max(worst.values()) < 0.03, worst
