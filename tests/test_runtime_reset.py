"""``rhlf reset``: plans of straight moves around the other robots, and driving them on the emulator (virtual time)."""
from __future__ import annotations

import math
import os
import signal
import time

import pytest

from aria_link.clock import VirtualClock
from aria_link.client.robot import Robot
from aria_link.emulator import Emulator, RobotSpec

from rhlf.control.geometry import Pose
from rhlf.estimation.estimator import PoseEstimator
from rhlf.formation.scenario import load_scenario
from rhlf.runtime.assembly import emulated_camera
from rhlf.runtime.limits import robot_limits
from rhlf.runtime.reset import PathFollower, ResetDriver, ResetFailed, ResetSettings, wait_initialised
from rhlf.runtime.reset_plan import ResetError, RobotPath, plan_reset
from rhlf.runtime.reset_plan import _seg_dist
from rhlf.runtime.signals import stop_signals

R = {"A": 0.25, "B": 0.25, "C": 0.25}


def _clear_all_along(plan, current, starts, radii, margin):
    """Every straight move of the plan keeps the others' bodies at the margin, or no closer than at its ends."""
    where = {r: (p.x, p.y) for r, p in current.items()}
    for path in plan:
        pts = [(path.start.x, path.start.y), *path.points]
        for a, b in zip(pts, pts[1:]):
            for other, p in where.items():
                if other != path.robot:
                    need = min(radii[path.robot] + radii[other] + margin, math.dist(a, p), math.dist(b, p))
                    assert _seg_dist(p, a, b) >= max(need, radii[path.robot] + radii[other]) - 1e-9
        where[path.robot] = (starts[path.robot].x, starts[path.robot].y)


def test_a_robot_standing_on_anothers_start_pose_is_moved_first():
    current = {"A": Pose(0.0, 0.0, 0.0), "B": Pose(2.0, 0.0, 1.0)}
    starts = {"A": Pose(2.0, 0.0, 0.0), "B": Pose(2.0, 2.0, 0.0)}
    plan = plan_reset(current, starts, R)
    assert [p.robot for p in plan] == ["B", "A"]
    assert plan[1].points == ((2.0, 0.0),) and plan[1].heading == 0.0
    _clear_all_along(plan, current, starts, R, 0.1)


def test_a_robot_in_the_way_is_driven_around():
    current = {"A": Pose(0.0, 0.0, 0.0), "B": Pose(1.5, 0.0, 0.0)}
    starts = {"A": Pose(3.0, 0.0, 0.0), "B": Pose(1.5, 0.0, 0.0)}
    plan = plan_reset(current, starts, R)
    a = next(p for p in plan if p.robot == "A")
    assert len(a.points) == 2 and abs(a.points[0][1]) >= 0.6, "a detour beside B"
    _clear_all_along(plan, current, starts, R, 0.1)


def test_no_collision_free_plan_is_refused_naming_the_robots():
    current = {"A": Pose(0.0, 0.0, 0.0), "B": Pose(0.55, 0.0, 0.0)}       # each on the other's start
    starts = {"A": Pose(0.55, 0.0, 0.0), "B": Pose(0.0, 0.0, 0.0)}
    with pytest.raises(ResetError, match="no collision-free order of straight moves: A's way to its start pose is "
                                         "blocked by B; B's way to its start pose is blocked by A: move the robots "
                                         "apart by hand"):
        plan_reset(current, starts, R)
    with pytest.raises(ResetError, match="no start pose or radius for C"):
        plan_reset({**current, "C": Pose(5, 5, 0)}, starts, R)


def test_neighbours_closer_than_the_margin_may_move_apart():
    current = {"A": Pose(0.0, 0.0, 0.0), "B": Pose(0.55, 0.0, 0.0)}       # 5 cm between the bodies
    starts = {"A": Pose(-1.0, 0.0, 0.0), "B": Pose(1.5, 0.0, 0.0)}
    plan = plan_reset(current, starts, R)
    assert all(len(p.points) == 1 for p in plan)


def test_the_follower_turns_drives_and_turns():
    path = RobotPath("A", Pose(0.0, 0.0, 0.0), ((0.0, 1.0),), math.pi)
    f = PathFollower(path, ResetSettings(), robot_limits_p3dx())
    v, w = f.command(Pose(0.0, 0.0, 0.0))
    assert v == 0.0 and w > 0, "turns towards the point first"
    v, w = f.command(Pose(0.0, 0.0, math.pi / 2))
    assert 0 < v <= 0.15, "then drives, slowly"
    v, w = f.command(Pose(0.0, 0.995, math.pi / 2))
    assert v == 0.0 and w > 0, "there: turns to the start heading"
    assert f.command(Pose(0.0, 1.0, math.pi - 0.01)) == (0.0, 0.0) and f.done


def robot_limits_p3dx():
    from rhlf.control.law import P3DX_LIMITS
    return P3DX_LIMITS


# ------------------------------------------------------------------------------------------ on the emulator

SCENARIO = load_scenario("switch")
#: Where the last trial left them: R2 on R1's start pose.
OFF = {"R1": (2.4, 1.6, 2.0), "R2": (0.5, 1.5, 0.3), "R3": (-0.6, 0.4, -1.0)}


class Lab:
    """The three robots on the emulator (virtual time) away from their start poses, their clients and estimators;
    ``camera``: the emulated ceiling camera's fixes, else odometry from the known poses."""

    def __init__(self, camera: bool, poses=OFF) -> None:
        self.clock = VirtualClock()
        profiles = {"R1": "amigo-sh", "R2": "p3dx-sh", "R3": "p3dx-sh"}
        self.emu = Emulator([RobotSpec(profiles[n], name=n, pose=p) for n, p in poses.items()], "inproc",
                            clock=self.clock, seed=2, inproc_prefix=f"reset{id(self):x}-")
        done = self.emu.call_advancing({n: (lambda u=u, n=n: Robot.connect(u, clock=self.clock, name=n,
                                                                           handle_signals=False))
                                        for n, u in self.emu.urls.items()}, step_s=0.01, timeout_s=30.0)
        self.robots = done.results
        assert not done.errors and not done.unfinished
        self.estimators = {n: PoseEstimator() for n in self.robots}
        self.camera = emulated_camera(self.emu.true_poses, self.clock.now, 5.0, 0.2, 0.005, math.radians(0.5), 1) \
            if camera else None
        self.driver = None
        self.interrupt_at: float | None = None

    def advance(self) -> None:
        if self.interrupt_at is not None and self.clock.now() >= self.interrupt_at:
            self.interrupt_at = None
            os.kill(os.getpid(), signal.SIGTERM)       # as from the operator's terminal
        marks = dict(self.driver.cycles) if self.driver is not None else None
        self.emu.advance_to_next_sip()
        if self.camera is not None:
            for f in self.camera.poll(self.clock.now()):
                self.estimators[f.robot].add_fix(f.t_image_s, f.x_m, f.y_m, f.theta_rad, f.cov)
        deadline = time.monotonic() + 5.0
        while marks is not None and time.monotonic() < deadline and \
                any(self.driver.cycles[n] <= marks[n] for n in self.robots if self.emu[n].plugged):
            time.sleep(0.0002)

    def start(self):
        limits = {n: robot_limits(r.profile, r.config) for n, r in self.robots.items()}
        self.driver = ResetDriver(self.robots, self.estimators, limits, ResetSettings(), self.advance)
        if self.camera is None:
            for _ in range(3):
                self.advance()
            for n, e in self.estimators.items():
                e.initialise(*self.emu[n].true_pose)           # the pose the last run's log gave
        else:
            assert wait_initialised(self.estimators, 5.0, self.advance, self.clock.now) == []
            for _ in range(10):
                self.advance()                                   # a few fixes more
        current = {n: self.driver.pose(n) for n in self.robots}
        radii = {n: r.profile.radius_m for n, r in self.robots.items()}
        return plan_reset(current, SCENARIO.robots, radii)

    def close(self) -> None:
        for r in self.robots.values():
            r.close()
        self.emu.close()


@pytest.fixture(params=[True, False], ids=["camera", "odometry"])
def lab(request):
    lab = Lab(camera=request.param)
    try:
        yield lab
    finally:
        lab.close()


def test_every_robot_ends_at_its_start_pose_one_at_a_time(lab):
    plan = lab.start()
    assert [p.robot for p in plan] == ["R2", "R1", "R3"], "R2 leaves R1's start pose first"
    moving_at_once = []
    true = {}

    def watch():
        speeds = lab.emu.true_velocities()
        moving_at_once.append(sum(abs(v) > 1e-3 or abs(w) > 1e-3 for v, w in speeds.values()))

    base = lab.advance

    def advance():
        base()
        watch()
    lab.driver.advance = advance
    lab.driver.run(plan)
    for n, start in SCENARIO.robots.items():
        x, y, th = true[n] = lab.emu[n].true_pose
        assert math.hypot(x - start.x, y - start.y) < 0.04, (n, true[n], start)
        assert abs(math.remainder(th - start.theta, math.tau)) < math.radians(4), (n, true[n], start)
    assert max(moving_at_once) == 1, "one robot at a time"
    for n in lab.robots:
        cmds = [c for c in lab.emu[n].commands if c.name == "VEL"]
        assert max(abs(c.arg or 0) for c in cmds) <= 150, "slowly: 0.15 m/s at most"


def test_a_signal_mid_reset_stops_the_robot(lab):
    plan = lab.start()
    lab.interrupt_at = lab.clock.now() + 3.0
    with stop_signals(), pytest.raises(KeyboardInterrupt):
        lab.driver.run(plan)
    moving = plan[0].robot
    lab.driver.advance = None
    for _ in range(40):                                     # 4 s: braked to a standstill
        lab.advance()
    assert lab.emu.true_velocities()[moving] == (0.0, 0.0)
    last = [c for c in lab.emu[moving].commands if c.name == "VEL"][-1]
    assert last.arg == 0, "commanded zero on the way out"


def test_a_lost_link_mid_reset_stops_the_reset():
    lab = Lab(camera=False)
    try:
        plan = lab.start()
        moving = plan[0].robot
        base = lab.advance
        t_unplug = lab.clock.now() + 2.0

        def advance():
            if lab.clock.now() >= t_unplug and lab.emu[moving].plugged:
                lab.emu.unplug(moving)
            base()
        lab.driver.advance = advance
        with pytest.raises(ResetFailed, match=f"{moving}: link lost"):
            lab.driver.run(plan)
        lab.driver.advance = None
        for _ in range(40):
            lab.advance()
        assert all(v == (0.0, 0.0) for v in lab.emu.true_velocities().values()), "the watchdog and the zeros"
    finally:
        lab.close()


# ------------------------------------------------------------------------------------------ rhlf reset CONFIG

def _lab_config(tmp_path, urls, camera="none"):
    robots = "".join(f'[robots.{n}]\nport = "{u}"\n' for n, u in urls.items())
    path = tmp_path / "lab.toml"
    path.write_text(f'[team]\nname = "reset"\nclock = "real"\nlog_dir = "{tmp_path / "runs"}"\n'
                    f'[scenario]\nfile = "switch"\n[camera]\nsource = "{camera}"\n{robots}')
    return str(path)


def _last_run(tmp_path, poses):
    """A run log whose last rows leave each robot at ``poses``."""
    from rhlf.runtime.runlog import RunLog
    (tmp_path / "runs").mkdir(exist_ok=True)
    with RunLog(tmp_path / "runs" / "reset_switch_paper.csv") as log:
        for k in range(3):
            for n, (x, y, th) in poses.items():
                log.write({"t": 10.0 + k, "robot": n, "role": "follower", "state": "stopped",
                           "x": x + 0.1 * (k - 2), "y": y, "theta": th})


@pytest.fixture
def tcp_lab():
    from aria_link.clock import RealClock
    emus = []

    def make(poses):
        profiles = {"R1": "amigo-sh", "R2": "p3dx-sh", "R3": "p3dx-sh"}
        emu = Emulator([RobotSpec(profiles[n], name=n, pose=p) for n, p in poses.items()], "tcp", clock=RealClock(),
                       tcp_port=0)
        emus.append(emu)
        return emu
    yield make
    for e in emus:
        e.close()


def test_reset_dry_run_prints_the_plan_from_the_last_run_log_and_moves_nothing(tmp_path, tcp_lab, capsys):
    from aria_tools.rhlf_cli import main
    emu = tcp_lab(OFF)
    _last_run(tmp_path, OFF)
    assert main(["reset", _lab_config(tmp_path, emu.urls), "--dry-run"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "R2: from (0.50, 1.50) m, 17 deg to (0.00, 2.50) m, -90 deg: 1 straight move, 1.12 m"
    assert [line.split(":")[0] for line in out] == ["R2", "R1", "R3", "rhlf reset"]
    assert out[-1] == "rhlf reset: dry run, nothing moved"
    assert all(c.arg == 0 for n in OFF for c in emu[n].commands if c.name == "VEL")


def test_reset_refuses_what_it_cannot_do_in_one_line(tmp_path, tcp_lab, capsys):
    from aria_tools.rhlf_cli import main
    swapped = {"R1": (0.0, 2.5, 0.0), "R2": (0.5, 1.5, 0.0), "R3": (0.5, 0.0, 1.57)}
    emu = tcp_lab(swapped)
    cfg = _lab_config(tmp_path, emu.urls)
    assert main(["reset", cfg]) == 2
    assert "no pose of R1, R2, R3 in the run logs of" in capsys.readouterr().err
    _last_run(tmp_path, {"R1": (0.0, 2.5, 0.0), "R2": (0.55, 1.5, 0.0), "R3": (0.5, 0.0, 1.57)})
    (tmp_path / "runs" / "reset_switch_paper.csv").rename(tmp_path / "last.csv")
    assert main(["reset", cfg, "--from-log", str(tmp_path / "last.csv")]) == 1
    assert "rhlf reset: error: no collision-free order of straight moves: R1's way to its start pose is blocked by " \
           "R2; R2's way to its start pose is blocked by R1: move the robots apart by hand" in capsys.readouterr().err
    assert all(c.arg == 0 for n in swapped for c in emu[n].commands if c.name == "VEL"), "nothing moved"
    assert main(["reset", _lab_config(tmp_path, {"R1": "emu://R1", "R2": "emu://R2", "R3": "emu://R3"})]) == 2
    assert "on emu:// ports: a new emulator puts them at their start poses" in capsys.readouterr().err


@pytest.mark.realtime
def test_reset_drives_the_tcp_emulators_robots_back_in_real_time(tmp_path, tcp_lab, capsys):
    from aria_tools.rhlf_cli import main
    near = {"R1": (0.75, 1.4, 0.3), "R2": (0.1, 2.3, -1.2), "R3": (0.5, 0.0, math.pi / 2)}
    emu = tcp_lab(near)
    _last_run(tmp_path, near)
    assert main(["reset", _lab_config(tmp_path, emu.urls)]) == 0
    assert "rhlf reset: every robot at its start pose" in capsys.readouterr().out
    for n, start in SCENARIO.robots.items():
        x, y, th = emu[n].true_pose
        assert math.hypot(x - start.x, y - start.y) < 0.04, (n, emu[n].true_pose)
        assert abs(math.remainder(th - start.theta, math.tau)) < math.radians(4), (n, emu[n].true_pose)
    assert all(emu[n].commands[-1].name == "CLOSE" for n in near), "every robot closed at the end"
