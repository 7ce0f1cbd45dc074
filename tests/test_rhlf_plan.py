"""Cooperative plans: what a robot publishes, how a follower predicts along it, and what it changes in a run."""
from __future__ import annotations

import math

import numpy as np
import pytest

from rhlf.control.geometry import BearingFrame, Pose
from rhlf.control.law import Gains, P3DX_LIMITS, arc_step
from rhlf.control.predict import closed_loop_commands
from rhlf.formation.desired import RobotState
from rhlf.formation.follower import FollowerController
from rhlf.formation.leader import LeaderProgram, Segment
from rhlf.formation.plan import Plan, current_plan, program_plan, usable_plans
from rhlf.formation.scenario import load_scenario
from rhlf.formation.team import predict_team
from rhlf.runtime.bus import InProcessBus, InProcessHub
from rhlf.runtime.cores import LeaderCore
from rhlf.runtime.emulated import EmulatedTeam, TeamSettings
from rhlf.runtime.messages import MAX_PLAN_STEPS, Codec, Message, MessageError, authorised, plan_body
from rhlf.runtime.team_state import TeamView
from rhlf.sim.metrics import follower_metrics
from rhlf.sim.simulator import simulate

SWITCH = load_scenario("switch")
TURN = LeaderProgram((Segment(0.0, 1.0, 0.15, 0.0), Segment(1.0, 10.0, 0.15, 0.4)))


def worst_per_phase(res):
    out = []
    for p in res.scenario.phases:
        ts = [follower_metrics(res.t, np.asarray(log.e), np.asarray(log.gains), [p]).phases[0].t_e
              for log in res.logs.values()]
        out.append(math.inf if None in ts else max(ts))
    return out


def test_plan_commands_age_and_clock_shift():
    p = Plan("R1", 10.0, 0.1, (0.1, 0.2, 0.3), (0.0, 0.1, 0.2))
    assert p.command(9.0) == (0.1, 0.0) and p.command(10.15) == (0.2, 0.1) and p.command(99.0) == (0.3, 0.2)
    assert p.end == pytest.approx(10.3)
    assert p.usable(10.2) and not p.usable(10.31) and not p.usable(9.9)
    assert not Plan("R1", 10.0, 0.1, (0.1,) * 20, (0.0,) * 20).usable(10.6)        # older than 0.5 s
    teleop = current_plan("R1", 10.0, 0.1, 0.3, 0.1)
    assert not teleop.known and teleop.usable(10.4)                                 # holds until the next one
    assert p.shifted(-10.0).t0 == 0.0 and p.shifted(-10.0).v == p.v
    assert usable_plans({"R1": p, "R2": teleop}, 10.35) == {"R2": teleop}
    with pytest.raises(ValueError, match="equally long"):
        Plan("R1", 0.0, 0.1, (0.1,), ())
    with pytest.raises(ValueError, match="dt must be > 0"):
        Plan("R1", 0.0, 0.0, (0.1,), (0.0,))


def test_program_plan_is_what_the_leader_will_apply_within_its_limits():
    core = LeaderCore("R1", TURN, P3DX_LIMITS, 0.1, resume_ramp_s=0.0)
    core.t0 = 100.0
    core.decide(100.0, 0.0, 0.0)
    plan = core.plan()
    assert plan.t0 == pytest.approx(100.0) and plan.known and len(plan.v) == 25
    applied = [(core.decide(100.0 + 0.1 * k, 0.0, 0.0).v, None) for k in range(1, 25)]
    assert np.allclose(plan.v[1:], [a[0] for a in applied])
    assert max(np.abs(np.diff(plan.v))) <= P3DX_LIMITS.a_max * 0.1 + 1e-12
    assert max(np.abs(np.diff(plan.w))) <= P3DX_LIMITS.alpha_max * 0.1 + 1e-12
    teleop = LeaderCore("R1", None, P3DX_LIMITS, 0.1)
    teleop.t0 = 0.0
    teleop.decide(1.0, 0.0, 0.0, mono=1.0)
    assert teleop.plan() is None                                                     # no stream: no plan
    teleop.teleop(1.0, 0.3, 0.2)
    teleop.decide(1.05, 0.0, 0.0, mono=1.05)
    p = teleop.plan()
    assert p.t0 == 1.05 and not p.known and (p.v, p.w) == ((0.3,), (0.2,))


def test_plan_message_roundtrip_and_validation():
    codec = Codec(b"k")
    body = plan_body("R2", 12.3, 0.1, [0.123456789] * 20, [-0.05] * 20)
    msg = codec.decode(codec.encode(Message("plan", "R2", 7, 12.3, body)))
    assert msg.body["v"][0] == 0.1235 and msg.body["known"] is True and len(msg.body["w"]) == 20
    assert authorised(msg, "server") is None
    assert "sent by 'R3'" in authorised(Message("plan", "R3", 1, 0.0, body), "server")
    for bad, why in (({**body, "w": [0.0] * 19}, "differ in length"), ({**body, "dt": 0.0}, r"^plan message: body\.dt: must be > 0"),
                     ({**body, "v": []}, "list of 1-"), ({**body, "v": [0.1] * (MAX_PLAN_STEPS + 1)}, "list of 1-"),
                     ({**body, "known": "yes"}, "body.known: must be true or false")):
        with pytest.raises(MessageError, match=why):
            codec.decode(codec.encode(Message("plan", "R2", 8, 12.3, bad)))
    view = TeamView(0.5)
    view.on_plan(msg)
    view.on_plan(Codec().decode(Codec().encode(Message("plan", "R2", 9, 12.0, plan_body("R2", 12.0, 0.1, [0], [0])))))
    assert view.plans(["R1", "R2"])["R2"].t0 == 12.3                                # an older plan is ignored


def test_prediction_follows_a_turning_leaders_plan_and_ignores_a_stale_one():
    sched = SWITCH.schedule
    lead = RobotState(Pose(0.0, 0.0, 0.0), 0.15, 0.0)
    plan = program_plan("R1", TURN, 0.0, 25, 0.1, P3DX_LIMITS, 0.15, 0.0)
    got = predict_team(sched, 0.0, {"R1": lead}, ["R1"], 20, 0.1, BearingFrame.LEADER, P3DX_LIMITS,
                       plans={"R1": plan})["R1"]
    pose = lead.pose
    for k in range(20):
        assert got[k].pose.x == pytest.approx(pose.x) and got[k].pose.theta == pytest.approx(pose.theta)
        pose = arc_step(pose, plan.v[k], plan.w[k], 0.1)
    assert got[-1].pose.theta > 0.3                                                  # it turns, as planned
    straight = predict_team(sched, 0.0, {"R1": lead}, ["R1"], 20, 0.1, BearingFrame.LEADER, P3DX_LIMITS)["R1"]
    assert straight[-1].pose.theta == 0.0
    ctl = FollowerController("R2", sched, "fast")
    stale = {"R1": plan.shifted(-1.0)}
    states = {"R1": lead}
    a = ctl.step(0.0, Pose(0.0, 1.2, 0.0), states, plans=stale)
    plan_a = ctl.plan()
    ctl.reset()
    b = ctl.step(0.0, Pose(0.0, 1.2, 0.0), states, plans={})
    assert (a.v, a.w) == (b.v, b.w) and plan_a.v == ctl.plan().v


def test_a_followers_plan_starts_with_its_command_and_stays_in_its_limits():
    ctl = FollowerController("R3", SWITCH.schedule, "fast")
    states = {r: RobotState(p) for r, p in SWITCH.robots.items()}
    cmd = ctl.step(0.0, SWITCH.robots["R3"], states, plans={})
    plan = ctl.plan()
    assert plan.v[0] == pytest.approx(cmd.v) and plan.w[0] == pytest.approx(cmd.w)
    assert len(plan.v) == 20 and max(abs(v) for v in plan.v) <= P3DX_LIMITS.v_max
    assert max(np.abs(np.diff((0.0,) + plan.v))) <= P3DX_LIMITS.a_max * 0.1 + 1e-12
    ctl.step(0.1, SWITCH.robots["R3"], states)
    assert ctl.plan() is None                                                          # no team plans: none
    vs, ws = closed_loop_commands([0.0, 0.0, 0.0], np.full(5, 0.15), np.zeros(5), Gains(1, 1, 1), dt=0.1)
    assert np.allclose(vs, 0.15) and np.allclose(ws, 0.0)                               # in formation: v_d


@pytest.fixture(scope="module")
def switch_runs():
    return {k: simulate(SWITCH, "fast", duration=130.0, plans=p, teleop=t)
            for k, p, t in (("none", False, False), ("plans", True, False), ("teleop", True, True))}


def test_plans_make_the_sequential_phase_faster_and_never_slower(switch_runs):
    without, with_plans, teleop = (worst_per_phase(switch_runs[k]) for k in ("none", "plans", "teleop"))
    assert all(a < b - 0.5 for a, b in zip(with_plans, without))     # R3 knows where R2 is going (6.9 -> 5.9 s,
    # 8.1 -> 7.1 s)
    assert all(a <= b + 0.1 for a, b in zip(with_plans, without))
    assert all(a <= b + 0.1 for a, b in zip(teleop, without))   # a leader of unknown future: no worse


def test_a_followers_plan_predicts_what_it_then_does(switch_runs):
    res = switch_runs["plans"]
    ctl = FollowerController("R2", SWITCH.schedule, "fast")
    cmds = res.commands["R2"]
    errs, naive = [], []
    for k in range(700, 1200, 50):                         # the sequential phase, R2 closing on R1
        t = res.t[k]
        states = {r: RobotState(Pose(*res.poses[r][k]), *res.commands[r][k - 1]) for r in res.poses}
        ctl.reset(*cmds[k - 1])
        ctl.step(t, Pose(*res.poses["R2"][k]), states, plans={})
        plan = ctl.plan()
        errs.append(np.abs(np.array(plan.v[:10]) - cmds[k:k + 10, 0]).mean())
        naive.append(np.abs(cmds[k - 1, 0] - cmds[k:k + 10, 0]).mean())
    assert np.mean(errs) < 0.02 and np.mean(errs) <= np.mean(naive) + 1e-9


def test_agents_publish_plans_on_the_bus_and_followers_use_them():
    seen = []
    with EmulatedTeam(SWITCH, TeamSettings(gains="fast")) as team:
        probe = InProcessBus(team.hub)
        probe.subscribe("plan", seen.append)
        team.run(3.0)
    senders = {m.sender for m in seen}
    assert senders == {"R1", "R2", "R3"}
    r1 = [m for m in seen if m.sender == "R1"][-1].body
    assert r1["known"] and len(r1["v"]) == 25 and r1["v"][0] == pytest.approx(0.15, abs=1e-3)
    assert all(len(m.body["v"]) == 20 for m in seen if m.sender != "R1")


@pytest.mark.parametrize("follower", ["R2", "R3"])
@pytest.mark.parametrize("compiled", [True, False])
def test_the_array_path_along_plans_is_the_team_roll_out(follower, compiled, monkeypatch):
    """planned_path (compiled, or a few array operations) predicts what predict_team + desired_path do along the
    same plans."""
    from rhlf.control import predict_jit
    from rhlf.formation.team import desired_path, planned_path
    if compiled and not predict_jit.AVAILABLE:
        pytest.skip("numba not installed")
    monkeypatch.setattr(predict_jit, "AVAILABLE", compiled)
    sched = SWITCH.schedule
    t = 20.0
    states = {"R1": RobotState(Pose(3.5, 1.5, 0.2), 0.15, 0.05), "R2": RobotState(Pose(3.2, 2.7, 0.1), 0.2, 0.0)}
    plans = {"R1": program_plan("R1", TURN, 0.5, 25, 0.1, P3DX_LIMITS, 0.15, 0.05).shifted(t - 0.5),
             "R2": Plan("R2", t - 0.1, 0.1, tuple(np.linspace(0.2, 0.3, 20)), tuple(np.linspace(0.0, 0.1, 20)))}
    fast = planned_path(sched, follower, t, states, plans, 20, 0.1, BearingFrame.LEADER, P3DX_LIMITS)
    pred = predict_team(sched, t, states, sched.relation_at(follower, t).new.leaders, 20, 0.1, BearingFrame.LEADER,
                        P3DX_LIMITS, plans=plans)
    slow = desired_path(sched, follower, t, pred, 20, 0.1, BearingFrame.LEADER)
    assert np.allclose(fast[2], slow[2], atol=1e-9)                                    # the increments
    assert np.allclose(fast[0], slow[0], atol=2e-3) and np.allclose(fast[1], slow[1], atol=2e-3)
    # across the switch at 60 s the gain decision's path holds the relation in force (collateral) to its end
    late = {r: p.shifted(39.0) for r, p in plans.items()}
    held = planned_path(sched, follower, 59.0, states, late, 20, 0.1, BearingFrame.LEADER, P3DX_LIMITS)
    pred = predict_team(sched, 59.0, states, ("R1", "R2"), 20, 0.1, BearingFrame.LEADER, P3DX_LIMITS, plans=late)
    assert np.allclose(held[2], desired_path(sched, follower, 59.0, pred, 20, 0.1, BearingFrame.LEADER)[2], atol=1e-9)


def test_a_relation_change_ahead_is_held_for_the_decision_and_planned_for_the_plan():
    """Within 2 s of the switch to sequential, R2's decision path keeps tracking its collateral place (its gains
    are chosen afresh at the switch), while its published plan already turns towards the sequential place."""
    from rhlf.formation.team import desired_path
    sched = SWITCH.schedule
    states = {"R1": RobotState(Pose(9.5, 1.5, 0.0), 0.15, 0.0), "R2": RobotState(Pose(9.5, 2.5, 0.0), 0.15, 0.0)}
    pred = {"R1": [RobotState(arc_step(Pose(9.5, 1.5, 0.0), 0.15, 0.0, 0.1 * k), 0.15, 0.0) for k in range(21)]}
    held = desired_path(sched, "R2", 59.0, pred, 20, 0.1, BearingFrame.LEADER)
    crossing = desired_path(sched, "R2", 59.0, pred, 20, 0.1, BearingFrame.LEADER, hold=False)
    assert np.allclose(held[2][:, 0], 0.015) and np.allclose(held[2][:, 1:], 0.0)      # straight on at 0.15 m/s
    assert np.allclose(crossing[2][:9], held[2][:9]) and np.hypot(*crossing[2][9, :2]) > 1.0   # the jump at 60 s
    ctl = FollowerController("R2", sched, gains="fast", dt=0.1)
    ctl.reset(0.15, 0.0)
    cmd = ctl.step(59.0, Pose(9.5, 2.5, 0.0), states, plans={
        "R1": program_plan("R1", SWITCH.leader, 59.0, 25, 0.1, P3DX_LIMITS, 0.15, 0.0)})
    plan = ctl.plan()
    assert cmd.w == 0.0 and max(abs(w) for w in plan.w[:10]) < 1e-9       # in its place until the switch,
    assert max(abs(w) for w in plan.w[10:]) > 0.1                             # then turning, in the plan only
