"""The emulated ceiling camera: frame rate, latency with the true image time, field of view, noise, dropouts,
outliers, outages, position-only mode, determinism for a seed."""

from __future__ import annotations

import math
import statistics

import pytest

from aria_link.emulator.camera import CameraFix, CeilingCamera, FieldOfView


class World:
    """Two robots moving at constant speed along x; truth at the current time."""

    def __init__(self) -> None:
        self.t = 0.0

    def poses(self):
        return {"b": (0.1 * self.t, 1.0, 0.5), "a": (0.1 * self.t, -1.0, -0.5)}


def run(world: World, cam: CeilingCamera, until_s: float, dt_s: float = 0.01) -> list[CameraFix]:
    out: list[CameraFix] = []
    n = round(until_s / dt_s)
    for k in range(n + 1):
        world.t = k * dt_s
        for f in cam.poll(world.t):
            assert f.t_delivery_s <= world.t + 1e-12  # never delivered early
            out.append(f)
    return out


def test_frame_rate_latency_and_true_image_time():
    w = World()
    cam = CeilingCamera(w.poses, frame_rate_hz=5.0, latency_s=0.5, noise_std_m=0.0, noise_std_rad=0.0)
    fixes = run(w, cam, 10.0)
    a = [f for f in fixes if f.robot == "a"]
    # frames at 0, 0.2, ..., 9.4 delivered by 10 s (9.6 and later still in flight)
    assert len(a) == 48
    assert cam.in_flight() > 0
    for f in a:
        assert f.t_delivery_s == pytest.approx(f.t_image_s + 0.5)
        assert f.x_m == pytest.approx(0.1 * f.t_image_s)  # the pose at the image time, not at delivery
        assert f.theta_rad == pytest.approx(-0.5)
    gaps = [b.t_image_s - a_.t_image_s for a_, b in zip(a, a[1:])]
    assert all(g == pytest.approx(0.2) for g in gaps)


def test_a_fix_is_delivered_at_the_first_poll_its_latency_has_passed_despite_rounding():
    # polled once per 0.1 s SIP cycle on summed times (2.0 + 0.2 > 2.2 in floating point): every fix comes out
    # at the poll 0.2 s after its image, none a cycle late
    w = World()
    cam = CeilingCamera(w.poses, frame_rate_hz=5.0, latency_s=0.2, noise_std_m=0.0, noise_std_rad=0.0)
    delays = []
    for _ in range(300):
        w.t += 0.1
        delays += [w.t - f.t_image_s for f in cam.poll(w.t)]
    assert len(delays) == 2 * 149
    assert all(d == pytest.approx(0.2, abs=1e-6) for d in delays)


def test_field_of_view():
    w = World()
    cam = CeilingCamera(w.poses, field_of_view=FieldOfView(-2.0, 2.0, 0.0, 2.0), latency_s=0.0)
    fixes = run(w, cam, 1.0)
    assert {f.robot for f in fixes} == {"b"}
    assert cam.stats.out_of_view == cam.stats.frames
    with pytest.raises(ValueError):
        FieldOfView(1.0, 0.0, 0.0, 1.0)


def test_noise_statistics_dropouts_and_outliers():
    w = World()
    cam = CeilingCamera(
        w.poses,
        frame_rate_hz=50.0,
        latency_s=0.0,
        noise_std_m=0.02,
        noise_std_rad=0.05,
        dropout_probability=0.2,
        outlier_fraction=0.1,
        seed=3,
    )
    fixes = run(w, cam, 40.0, dt_s=0.02)
    frames = cam.stats.frames
    assert cam.stats.dropouts == pytest.approx(0.2 * 2 * frames, rel=0.1)
    good = [f for f in fixes if not f.outlier]
    wild = [f for f in fixes if f.outlier]
    assert len(wild) == pytest.approx(0.1 * len(fixes), rel=0.15)
    ex = [f.x_m - 0.1 * f.t_image_s for f in good]
    eth = [math.remainder(f.theta_rad - (0.5 if f.robot == "b" else -0.5), math.tau) for f in good]
    assert statistics.pstdev(ex) == pytest.approx(0.02, rel=0.1)
    assert statistics.pstdev(eth) == pytest.approx(0.05, rel=0.1)
    assert abs(statistics.fmean(ex)) < 0.002
    assert max(abs(f.x_m - 0.1 * f.t_image_s) for f in wild) > 1.0  # wild means wild
    assert all(cam.field_of_view.contains(f.x_m, f.y_m) for f in wild)
    assert good[0].cov == ((0.02**2, 0.0, 0.0), (0.0, 0.02**2, 0.0), (0.0, 0.0, 0.05**2))


def test_outages_position_only_and_jitter():
    w = World()
    cam = CeilingCamera(
        w.poses, frame_rate_hz=10.0, latency_s=0.3, latency_jitter_s=0.1, heading=False, outages=[(2.0, 4.0)], seed=1
    )
    fixes = run(w, cam, 8.0)
    assert not any(2.0 <= f.t_image_s < 4.0 for f in fixes)
    assert cam.stats.frames_in_outage == 20
    assert all(f.theta_rad is None and len(f.cov) == 2 for f in fixes)
    assert all(f.t_delivery_s >= f.t_image_s + 0.3 for f in fixes)
    a = [f for f in fixes if f.robot == "a"]
    assert any(y.t_image_s < x.t_image_s for x, y in zip(a, a[1:]))  # jitter reorders deliveries


def test_deterministic_for_a_seed_and_different_for_another():
    def fixes(seed):
        w = World()
        cam = CeilingCamera(w.poses, noise_std_m=0.01, outlier_fraction=0.1, dropout_probability=0.1, seed=seed)
        return run(w, cam, 5.0)

    assert fixes(4) == fixes(4)
    assert fixes(4) != fixes(5)


def test_clock_and_bad_parameters():
    w = World()
    now = [0.0]
    cam = CeilingCamera(w.poses, clock=lambda: now[0], latency_s=0.0)
    assert len(cam.poll()) == 2

    class ClockObject:
        def now(self) -> float:
            return 1.0

    assert len(CeilingCamera(w.poses, clock=ClockObject(), latency_s=0.0).poll()) == 2
    with pytest.raises(ValueError):
        CeilingCamera(w.poses).poll()
    for bad in (dict(frame_rate_hz=0.0), dict(latency_s=-1.0), dict(outlier_fraction=1.5)):
        with pytest.raises(ValueError):
            CeilingCamera(w.poses, **bad)
