"""Control-core benchmark: gain-decision speed and convergence of every gain mode, side by side.

Run:  python benchmarks/bench_control.py            (about ten minutes on 2 cores)
      python benchmarks/bench_control.py --json out.json
      python benchmarks/bench_control.py --noise-only   (sections 6 and 7, about a minute)
      python benchmarks/bench_control.py --plans-only   (sections 8 and 9)

Prints, in one run:
1. time per gain decision over every decision of whole runs (median, p99): `paper` vectorised, `fast`, the
   scipy.optimize selector of the paper's problem, and the NMPC; the vectorised/scipy cost ratio over states
   logged along those runs, turning leaders included;
2. the metrics of docs/control.md for every scenario and gain mode (+ the NMPC, + `fast` variants), with the largest
   command and command change seen (limits check);
3. a grid study of constant gains of the `fast` law (k_x, k_y, k_θ) on switch and backwards;
4. every control goal of benchmarks/README.md with the measured figure and whether it is met;
5. a robustness check on randomly perturbed initial poses (seeded);
6. the steady formation error when the controllers see noisy pose estimates (seeded), with their covariance
   and without it;
7. settling under estimate noise: the worst follower's settling per phase with noisy estimates (and their
   covariance) against the same run on true poses, and the gain decision's time over every decision of it;
8. cooperative plans: `fast` per phase without plans, with them, and with a teleoperated leader's plan (its
   current command only), beside the best constant gains of the law per phase and the NMPC; the decision time
   with plans over every decision; the bytes per second the plan messages add per robot;
9. the minimum-time yardstick (rhlf/sim/min_time.py) per phase beside those figures.
Nothing here is asserted by the tests.
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
import time

import numpy as np

from rhlf.control.law import Gains, P3DX_LIMITS
from rhlf.formation.follower import FollowerController
from rhlf.control.gains import ConstantGains, FastGains, GainContext, PaperGains, ScipyPaperGains
from rhlf.control.geometry import Pose
from rhlf.formation.desired import RobotState
from rhlf.sim.nmpc import NmpcController
from rhlf.control.predict import SampledCost
from rhlf.formation.scenario import load_scenario
from rhlf.sim.simulator import simulate

SCENARIOS = ("switch", "backwards", "stop")
GOAL_SCENARIOS = ("switch", "backwards")
DT = 0.1


def factory(make_policy):
    return lambda name, scn, lim, fr: FollowerController(name, scn.schedule, make_policy(lim), lim, fr, scn.dt)


def nmpc_factory(name, scn, lim, fr):
    return NmpcController(name, scn.schedule, lim, fr, scn.dt)


VARIANTS = {
    "constant": None, "paper": None, "fast": None,
    "nmpc": nmpc_factory,
    "fast+team": factory(lambda lim: FastGains(limits=lim, team_prediction=True)),
    "fast+zeta": factory(lambda lim: FastGains(limits=lim, zeta_values=(0.5, 0.7, 1.0, 1.4, 2.0))),
    "fast-noextrap": factory(lambda lim: FastGains(limits=lim, predict_leader=False)),
    "fast+ctg": factory(lambda lim: FastGains(limits=lim, weights=SampledCost((1, 1, 1), cost_to_go=True))),
}


def run(scenario, mode, duration=None):
    s = load_scenario(scenario) if isinstance(scenario, str) else scenario
    ctl = VARIANTS.get(mode)
    return simulate(s, mode if ctl is None else "fast", duration=duration, controllers=ctl)


def worst_t_e(metrics, phase=0):
    """Largest settling time of the error norm over the followers in one phase (None if one never settles)."""
    ts = [m.phases[phase].t_e for m in metrics.values()]
    return None if any(t is None for t in ts) else max(ts)


def limits_seen(res):
    out = {}
    for name in res.logs:
        c = res.commands[name][:-1]
        out[name] = {"v_max": float(np.abs(c[:, 0]).max()), "w_max": float(np.abs(c[:, 1]).max()),
                     "a_max": float(np.abs(np.diff(c[:, 0])).max() / DT),
                     "alpha_max": float(np.abs(np.diff(c[:, 1])).max() / DT)}
    return out


def within_limits(seen, lim=P3DX_LIMITS):
    eps = 1e-9
    return all(d["v_max"] <= lim.v_max + eps and d["w_max"] <= lim.w_max + eps and d["a_max"] <= lim.a_max + eps
               and d["alpha_max"] <= lim.alpha_max + eps for d in seen.values())


def _times(seconds) -> dict:
    """Median, p99 and max (ms) and the count of decision times given in s."""
    ms = np.asarray(seconds, float) * 1e3
    if not ms.size:
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan"), "n": 0}
    return {"median": float(np.median(ms)), "p99": float(np.percentile(ms, 99)), "max": float(ms.max()),
            "n": int(ms.size)}


class CpuTimed:
    """A gain policy that also records the CPU time of its thread for each decision (s): on a loaded machine the
    wall time's tail is mostly the thread waiting for a core."""

    def __init__(self, policy) -> None:
        self.policy, self.cpu_s = policy, []

    def __getattr__(self, name):
        return getattr(self.policy, name)

    def select(self, ctx):
        c0 = time.thread_time()
        decision = self.policy.select(ctx)
        self.cpu_s.append(time.thread_time() - c0)
        return decision

    def reset(self) -> None:
        self.policy.reset()


#: The timed policies (None: the NMPC, which is no gain policy) and the scenarios run whole (the slow yardsticks
#: on backwards only: 2000 decisions, a turn among them).
TIMED = {
    "paper_vectorised": (lambda lim: PaperGains(), GOAL_SCENARIOS),
    "fast": (lambda lim: FastGains(limits=lim), GOAL_SCENARIOS),
    "fast_numpy": (lambda lim: FastGains(limits=lim, backend="numpy"), GOAL_SCENARIOS),
    "scipy": (lambda lim: ScipyPaperGains(), ("backwards",)),
    "nmpc": (None, ("backwards",)),
}


def timing_section(report):
    """Every gain decision of whole runs of switch and backwards (both with a turning leader: ω_d ≠ 0 for
    130-150 s and 50-70 s; scipy and the NMPC on backwards only), timed inside the policy as the runtime times
    it; median and p99 over all of them and over the turning ones alone. The vectorised/scipy cost agreement on
    every 10th state of the `paper` runs, turning states included."""
    times = {k: [] for k in TIMED}
    turning = {k: [] for k in TIMED}
    cpu = {k: [] for k in TIMED if TIMED[k][0] is not None}
    ctxs = []
    for key, (make_policy, scenarios) in TIMED.items():
        for sc in scenarios:
            timed: list[CpuTimed] = []

            def wrapped(lim, make_policy=make_policy):
                timed.append(CpuTimed(make_policy(lim)))
                return timed[-1]

            res = simulate(load_scenario(sc), key, controllers=factory(wrapped) if make_policy else nmpc_factory)
            for p in timed:
                cpu[key].extend(p.cpu_s)
            for log in res.logs.values():
                a = log.arrays()
                turn = np.abs(a["w_d"]) > 1e-9
                times[key].extend(a["decision_time_s"])
                turning[key].extend(a["decision_time_s"][turn])
                if key == "paper_vectorised":
                    for k in range(0, len(a["t"]), 10):
                        ctxs.append(GainContext(a["e"][k], float(a["v_d"][k]), float(a["w_d"][k]),
                                                float(a["v"][k - 1]) if k else 0.0,
                                                float(a["w"][k - 1]) if k else 0.0, DT))
    grid, sp, fast = PaperGains(), ScipyPaperGains(), FastGains()
    ratios = [grid.select(ctx).predicted_cost / sp.select(ctx).predicted_cost for ctx in ctxs]
    t = report["timing"] = {f"{k}_ms": _times(v) for k, v in times.items()}
    t.update({f"{k}_turning_ms": _times(v) for k, v in turning.items()})
    t.update({f"{k}_cpu_ms": _times(v) for k, v in cpu.items()})
    t.update({
        "fast_backend": fast._predictor(DT, fast.horizon_steps(DT)).backend,
        "speedup_vs_scipy": t["scipy_ms"]["median"] / t["paper_vectorised_ms"]["median"],
        "speedup_vs_scipy_cpu": t["scipy_cpu_ms"]["median"] / t["paper_vectorised_cpu_ms"]["median"],
        "cost_ratio_vectorised_over_scipy": {"max": max(ratios), "mean": float(np.mean(ratios)),
                                             "states": len(ctxs),
                                             "turning_states": sum(abs(c.w_d) > 1e-9 for c in ctxs)},
        "candidates": {"paper": int(grid._kx.size), "fast": int(fast._grid.shape[1])},
    })
    print("== 1. gain decision time: every decision of whole runs (per follower per sample) ==")
    print(f"  (fast: prediction backend {t['fast_backend']}; fast_numpy: the numpy form, used without numba)")
    for k in TIMED:
        a, b = t[f"{k}_ms"], t[f"{k}_turning_ms"]
        print(f"  {k:<17} {'+'.join(TIMED[k][1]):<16} median {a['median']:7.3f} ms  p99 {a['p99']:7.3f} ms  "
              f"max {a['max']:8.3f} ms"
              f"  ({a['n']} decisions; turning leader: median {b['median']:.3f}, p99 {b['p99']:.3f} ms, {b['n']})")
        if f"{k}_cpu_ms" in t:
            c = t[f"{k}_cpu_ms"]
            print(f"  {'':<17} {'thread CPU time':<16} median {c['median']:7.3f} ms  p99 {c['p99']:7.3f} ms  "
                  f"max {c['max']:8.3f} ms")
    c = t["cost_ratio_vectorised_over_scipy"]
    print(f"  vectorised is {t['speedup_vs_scipy']:.0f}x faster than scipy (wall medians; "
          f"{t['speedup_vs_scipy_cpu']:.0f}x in thread CPU time); cost ratio vectorised/scipy "
          f"over {c['states']} states ({c['turning_states']} turning): max {c['max']:.4f}, mean {c['mean']:.4f}")


def metrics_section(report):
    print("\n== 2. the metrics of docs/control.md per scenario and mode (t_e: |e| < 0.05, t_ey: |e_y| < 0.02, s after phase start) ==")
    report["runs"] = {}
    for sc in SCENARIOS:
        for mode in VARIANTS:
            if mode == "nmpc" and sc == "switch":
                duration = 130.0                  # the phases; the NMPC is slow
            else:
                duration = None
            t0 = time.perf_counter()
            res = run(sc, mode, duration)
            wall = time.perf_counter() - t0
            m = res.metrics(with_k_y=mode.startswith("fast"))
            seen = limits_seen(res)
            report["runs"][f"{sc}/{mode}"] = {"followers": {k: v.as_dict() for k, v in m.items()},
                                              "limits_seen": seen, "within_limits": within_limits(seen),
                                              "decision_ms_median": float(np.median(res.decision_times())) * 1e3,
                                              "wall_s": wall}
            cells = []
            for name, fm in m.items():
                ph = " ".join(f"{p.name}:{_f(p.t_e)}/{_f(p.t_ey)}" for p in fm.phases)
                cells.append(f"{name} {ph} ie2={fm.ie2:.2f}")
            print(f"  {sc:<9} {mode:<14} {' | '.join(cells)}  limits ok={within_limits(seen)}"
                  f"  decision {report['runs'][f'{sc}/{mode}']['decision_ms_median']:.2f} ms")


def _f(x):
    return "never" if x is None else f"{x:.1f}"


def grid_section(report):
    print("\n== 3. grid study: constant gains of the fast law (worst follower's t_e in the first phase) ==")
    grid = list(itertools.product((0.3, 0.5, 0.8, 1.2, 2.0), (1, 2, 4, 8, 16, 32, 64, 128),
                                  (0.3, 0.6, 1.0, 1.5, 2.5, 4.0)))
    report["grid"] = {}
    for sc in GOAL_SCENARIOS:
        s = load_scenario(sc)
        dur = s.phases[0].t1
        best = None
        best_eq7 = None
        for kx, ky, kt in grid:
            res = simulate(s, "constant", duration=dur,
                           controllers=factory(lambda lim, g=Gains(kx, kt, ky): ConstantGains(g)))
            w = worst_t_e(res.metrics())
            if w is not None and (best is None or w < best[0]):
                best = (w, kx, ky, kt)
            if ky == 1 and w is not None and (best_eq7 is None or w < best_eq7[0]):
                best_eq7 = (w, kx, ky, kt)
        report["grid"][sc] = {"best": best, "best_eq7": best_eq7, "size": len(grid)}
        print(f"  {sc:<9} best of {len(grid)}: t_e {best[0]:.1f} s at k_x={best[1]}, k_y={best[2]}, k_theta={best[3]};"
              f" best with k_y = 1 (eq. 7): " + (f"t_e {best_eq7[0]:.1f} s at k_x={best_eq7[1]}, k_theta={best_eq7[3]}"
                                                 if best_eq7 else "never settles"))


def goals_section(report):
    print("\n== 4. the control goals ==")
    t = report["timing"]
    goals = []

    def goal(text, measured, met):
        goals.append({"goal": text, "measured": measured, "met": bool(met)})
        print(f"  [{'met' if met else 'NOT met'}] {text}: {measured}")

    for k, name in (("paper_vectorised_ms", "paper"), ("fast_ms", "fast")):
        goal(f"{name} gain decision <= 0.2 ms (1/500 of 0.1 s), p99 of every decision",
             f"median {t[k]['median']:.3f} ms, p99 {t[k]['p99']:.3f} ms", t[k]["p99"] <= 0.2)
    goal("vectorised >= 5x faster than scipy", f"{t['speedup_vs_scipy']:.0f}x", t["speedup_vs_scipy"] >= 5)
    goal("vectorised cost <= 1.01 x scipy's (worst state)", f"{t['cost_ratio_vectorised_over_scipy']['max']:.4f}",
         t["cost_ratio_vectorised_over_scipy"]["max"] <= 1.01)
    for sc in GOAL_SCENARIOS:
        runs = report["runs"]
        te = {mode: _worst_doc(runs[f"{sc}/{mode}"]) for mode in ("fast", "constant", "nmpc", "paper")}
        best = report["grid"][sc]["best"][0]
        f = te["fast"]
        goal(f"{sc}: fast brings every follower's |e| < 0.05 within 8 s", _f(f), f is not None and f <= 8.0)
        goal(f"{sc}: fast at least as fast as the best constant gains of its law ({best:.1f} s)", _f(f),
             f is not None and f <= best + 1e-9)
        c = te["constant"]
        goal(f"{sc}: fast >= 3x as fast as the paper's constant gains ({_f(c)} s)",
             "n/a" if f is None else (f"{c / f:.1f}x" if c is not None else "constant never settles"),
             f is not None and (c is None or c >= 3 * f))
        n = te["nmpc"]
        goal(f"{sc}: fast within 1.5x of the NMPC ({_f(n)} s)", "n/a" if f is None or n is None else f"{f / n:.2f}x",
             f is not None and n is not None and f <= 1.5 * n)
        goal(f"{sc}: fast commands inside the P3-DX limits", str(runs[f"{sc}/fast"]["limits_seen"]),
             runs[f"{sc}/fast"]["within_limits"])
    report["goals"] = goals


def _worst_doc(run_doc):
    ts = [f["phases"][0]["t_e"] for f in run_doc["followers"].values()]
    return None if any(t is None for t in ts) else max(ts)


def robustness_section(report, cases_per_scenario=6):
    print("\n== 5. robustness: initial follower poses perturbed by up to 0.4 m and 0.6 rad (seed 1) ==")
    rng = np.random.default_rng(1)
    out = {}
    for sc in GOAL_SCENARIOS:
        base = load_scenario(sc)
        b = report["grid"][sc]["best"]
        best_const = Gains(b[1], b[3], b[2])
        rows = {"fast": [], "fast+team": [], "best constant": [], "nmpc": []}
        for _ in range(cases_per_scenario):
            robots = dict(base.robots)
            for f in base.followers:
                p = robots[f]
                robots[f] = Pose(p.x + rng.uniform(-0.4, 0.4), p.y + rng.uniform(-0.4, 0.4), p.theta + rng.uniform(-0.6, 0.6))
            s = dataclasses.replace(base, robots=robots, phases=(dataclasses.replace(base.phases[0], t1=40.0),))
            rows["fast"].append(worst_t_e(simulate(s, "fast", duration=40.0).metrics()))
            rows["fast+team"].append(worst_t_e(simulate(s, "fast", duration=40.0,
                                                         controllers=VARIANTS["fast+team"]).metrics()))
            rows["best constant"].append(worst_t_e(simulate(
                s, "constant", duration=40.0, controllers=factory(lambda lim: ConstantGains(best_const))).metrics()))
            rows["nmpc"].append(worst_t_e(simulate(s, "nmpc", duration=40.0, controllers=nmpc_factory).metrics()))
        out[sc] = rows
        for k, v in rows.items():
            vals = [x if x is not None else float("inf") for x in v]
            print(f"  {sc:<9} {k:<14} worst t_e per case {[_f(x) for x in v]}  mean {np.mean(vals):.2f} s")
    report["robustness"] = out


NOISE = (0.01, 0.026)        # σ of each pose estimate: 1 cm, 1.5° (the estimator benchmark's delayed-fix figures)
#: Further noise seeds of section 7 (its first is 3, as in section 6).
NOISE_SEEDS = (1, 2, 4, 5)
#: End (s) of the steady window (from 5 s) of the noise runs: until the leader's first change of command.
STEADY_UNTIL = {"switch": 55.0, "backwards": 50.0}


class WithoutCovariance:
    """A follower controller handed the same noisy estimates without their covariance (no filtering, no noise
    weighing from covariances: the controllers as they were before they used it)."""

    def __init__(self, controller):
        self._c = controller

    def step(self, t, own, leaders):
        strip = lambda st: RobotState(st.pose, st.v, st.w) if isinstance(st, RobotState) else st  # noqa: E731
        return self._c.step(t, strip(own), {r: strip(st) for r, st in leaders.items()})


def noise_section(report):
    """Steady formation error with noisy pose estimates, starting in formation; and the price in convergence."""
    seeds = (3,) + NOISE_SEEDS
    print(f"\n== 6. pose-estimate noise σ = {NOISE[0] * 100:.0f} cm, {np.degrees(NOISE[1]):.1f} deg, starting in "
          "formation: true RMS ‖e‖ from 5 s until the leader's first turn (at most 55 s), seed 3 (mean of seeds "
          f"{seeds}), mean |Δω| per sample ==")
    plain = lambda mode: lambda n, scn, lim, fr: WithoutCovariance(FollowerController(n, scn.schedule, mode, lim, fr, scn.dt))  # noqa: E731
    modes = {"constant": None, "paper": None, "fast": None, "constant, no cov.": plain("constant"),
             "fast, no cov.": plain("fast")}
    out = {}
    for sc in GOAL_SCENARIOS:
        base = load_scenario(sc)
        shape = base.schedule.entries[0].formation.nominal_shape(base.robots[base.group_leader])
        s = dataclasses.replace(base, robots={r: shape[r] for r in base.robots}, duration=55.0)
        for mode, ctl in modes.items():
            row = {}
            for seed in seeds:
                res = simulate(s, mode.split(",")[0], controllers=ctl, pose_noise=NOISE, seed=seed)
                steady = (res.t > 5.0) & (res.t < STEADY_UNTIL[sc])
                for f in res.logs:
                    e = res.true_errors(f)
                    rms = float(np.sqrt(np.mean(np.sum(e[steady] ** 2, axis=1))))
                    r = row.setdefault(f, {"rms": rms, "dw": float(np.abs(np.diff(res.commands[f][:-1, 1])).mean()),
                                           "rms_seeds": []})
                    r["rms_seeds"].append(rms)
            for r in row.values():
                r["rms_mean"] = float(np.mean(r["rms_seeds"]))
            out[f"{sc}/{mode}"] = row
            cells = " | ".join(f"{f} RMS ‖e‖ {v['rms']:.4f} ({v['rms_mean']:.4f}), |Δω| {v['dw']:.3f} rad/s"
                               for f, v in row.items())
            print(f"  {sc:<9} {mode:<17} {cells}")
    report["noise"] = out


class CpuTimed:
    """A gain policy that also records the thread CPU time (s) of every decision (wall time is in the decision)."""

    def __init__(self, policy, sink):
        self._policy, self._sink = policy, sink

    def __getattr__(self, name):
        return getattr(self._policy, name)

    def select(self, ctx):
        c0 = time.thread_time()
        d = self._policy.select(ctx)
        self._sink.append(time.thread_time() - c0)
        return d


def phase_settling(res):
    """Worst follower's settling of the true ‖e‖ < 0.05 per phase (s after its start; None: never)."""
    from rhlf.sim.metrics import follower_metrics
    out = []
    errs = {f: res.true_errors(f) for f in res.logs}
    for k, p in enumerate(res.scenario.phases):
        ts = [follower_metrics(res.t, errs[f], res.logs[f].arrays()["gains"], [p]).phases[0].t_e for f in res.logs]
        out.append(None if any(t is None for t in ts) else max(ts))
    return out


def noisy_settling_section(report):
    """`fast` with pose estimates of σ 1 cm / 1.5° (and that covariance) against true poses, every phase."""
    print(f"\n== 7. settling under estimate noise σ = {NOISE[0] * 100:.0f} cm, {np.degrees(NOISE[1]):.1f} deg (seed 3): "
          "worst follower's true ‖e‖ < 0.05 per phase, s after its start ==")
    out = {}
    for sc in GOAL_SCENARIOS:
        s = load_scenario(sc)
        dur = s.phases[-1].t1
        cpu = []

        def timed(name, scn, lim, fr, sink=cpu):
            return FollowerController(name, scn.schedule, CpuTimed(FastGains(limits=lim), sink), lim, fr, scn.dt)
        true = phase_settling(simulate(s, "fast", duration=dur))
        res = simulate(s, "fast", duration=dur, controllers=timed, pose_noise=NOISE, seed=3)
        wall = res.decision_times()
        noisy = phase_settling(res)
        ratios = [None if a is None or b is None else b / a for a, b in zip(true, noisy)]
        others = [phase_settling(simulate(s, "fast", duration=dur, pose_noise=NOISE, seed=k)) for k in NOISE_SEEDS]
        worst = [max(math.inf if o[i] is None else o[i] / true[i] for o in others + [noisy]) if true[i] else None
                 for i in range(len(true))]
        out[sc] = {"phases": [p.name for p in s.phases], "true": true, "noisy": noisy, "ratio": ratios,
                   "other_seeds": dict(zip(NOISE_SEEDS, others)), "worst_ratio": worst,
                   "decision_wall_ms": {"median": float(np.median(wall)) * 1e3,
                                        "p99": float(np.percentile(wall, 99)) * 1e3, "n": len(wall)},
                   "decision_cpu_ms": {"median": float(np.median(cpu)) * 1e3,
                                       "p99": float(np.percentile(cpu, 99)) * 1e3}}
        cells = ", ".join(f"{p.name} {_f(a)} -> {_f(b)} s" + (f" ({r:.2f}x)" if r is not None else "")
                          for p, a, b, r in zip(s.phases, true, noisy, ratios))
        d = out[sc]
        spread = ", ".join(f"{p.name} {r:.2f}x" for p, r in zip(s.phases, worst) if r is not None)
        print(f"  {sc:<9} worst ratio over seeds {(3,) + NOISE_SEEDS}: {spread}")
        print(f"  {sc:<9} true -> noisy: {cells}; decision over all {d['decision_wall_ms']['n']}: median / p99 "
              f"{d['decision_wall_ms']['median']:.3f} / {d['decision_wall_ms']['p99']:.3f} ms wall, "
              f"{d['decision_cpu_ms']['median']:.3f} / {d['decision_cpu_ms']['p99']:.3f} ms CPU")
    report["noisy_settling"] = out


def _per_phase(res):
    """Worst follower's settling of the logged ‖e‖ < 0.05 per phase (s after its start; None: never)."""
    m = res.metrics()
    return [None if any(f.phases[i].t_e is None for f in m.values()) else max(f.phases[i].t_e for f in m.values())
            for i in range(len(res.scenario.phases))]


#: The constant gains (k_x, k_y, k_θ) of the fast law tried per phase in section 8 (around section 3's best).
PHASE_GRID = tuple(itertools.product((0.5, 0.8, 1.2), (8, 16, 32, 64), (1.0, 1.5, 2.5)))


def _plan_traffic(res, codec=None):
    """Bytes of the plan and posture messages the run's robots would publish (mean per message, per robot)."""
    from rhlf.runtime.messages import Codec, Message, plan_body, posture_body
    codec = codec or Codec()
    out = {}
    for name, log in res.logs.items():
        plans = getattr(log, "plans", None)
        if not plans:
            continue
        sizes = [len(codec.encode(Message("plan", name, 10_000 + k, p.t0,
                                          plan_body(name, p.t0, p.dt, p.v, p.w, p.known))))
                 for k, p in enumerate(plans)]
        pose = res.poses[name][-1]
        posture = len(codec.encode(Message("posture", name, 10_000, 100.0, posture_body(
            name, 100.0, *pose, 0.15, 0.0, "running", (0.01, 0.01, 0.02), [0.75, 1.745, 0.3, 1.745]))))
        out[name] = {"plan_bytes": float(np.mean(sizes)), "posture_bytes": posture,
                     "plan_bytes_per_s": float(np.mean(sizes)) / res.scenario.dt}
    from rhlf.formation.plan import LEADER_PLAN_S, program_plan
    s = res.scenario
    gl, dt = s.group_leader, s.dt
    p = program_plan(gl, s.leader, 10.0, int(round(LEADER_PLAN_S / dt)), dt, P3DX_LIMITS, 0.15, 0.0)
    size = len(codec.encode(Message("plan", gl, 10_000, 1.797e9, plan_body(gl, 1.797e9, p.dt, p.v, p.w))))
    out[gl] = {"plan_bytes": float(size), "posture_bytes": None, "plan_bytes_per_s": size / dt}
    return out


def plans_section(report):
    """`fast` with and without cooperative plans (and with a teleoperated leader's plan), per phase, beside the best
    constant gains of the law per phase and the NMPC; the decision time with plans; the bus traffic plans add."""
    print("\n== 8. cooperative plans: worst follower's ‖e‖ < 0.05 per phase (s after its start) ==")
    out = {}
    for sc in GOAL_SCENARIOS:
        s = load_scenario(sc)
        dur = s.phases[-1].t1
        row = {}
        cpu = []

        def timed(name, scn, lim, fr, sink=cpu):
            return FollowerController(name, scn.schedule, CpuTimed(FastGains(limits=lim), sink), lim, fr, scn.dt)
        row["fast"] = _per_phase(simulate(s, "fast", duration=dur))
        res = simulate(s, "fast", duration=dur, controllers=timed, plans=True)
        row["fast+plans"] = _per_phase(res)
        row["fast+plans, teleop"] = _per_phase(simulate(s, "fast", duration=dur, plans=True, teleop=True))
        wall = res.decision_times()
        true = phase_settling(res)
        noisy = [phase_settling(simulate(s, "fast", duration=dur, pose_noise=NOISE, seed=k, plans=True))
                 for k in (3,) + NOISE_SEEDS]
        row["fast+plans, noisy (worst seed)"] = [None if any(o[i] is None for o in noisy) else max(o[i] for o in noisy)
                                                 for i in range(len(true))]
        noisy_ratio = [max(math.inf if o[i] is None else o[i] / true[i] for o in noisy) if true[i] else None
                       for i in range(len(true))]
        best = [None] * len(s.phases)
        for kx, ky, kt in PHASE_GRID:
            ts = _per_phase(simulate(s, "constant", duration=dur,
                                     controllers=factory(lambda lim, g=Gains(kx, kt, ky): ConstantGains(g))))
            best = [b if t is None or (b is not None and b[0] <= t) else (t, kx, ky, kt) for b, t in zip(best, ts)]
        row["best constant"] = [None if b is None else b[0] for b in best]
        nm = report.get("runs", {}).get(f"{sc}/nmpc")
        if nm is not None:
            f = nm["followers"].values()
            row["nmpc"] = [max(x["phases"][i]["t_e"] for x in f) if all(x["phases"][i]["t_e"] is not None for x in f)
                           else None for i in range(len(s.phases))]
        else:
            row["nmpc"] = _per_phase(simulate(s, "nmpc", duration=dur, controllers=nmpc_factory))
        out[sc] = {"phases": [p.name for p in s.phases], "settling": row,
                   "best_constant_gains": [None if b is None else b[1:] for b in best],
                   "decision_wall_ms": _times(wall), "decision_cpu_ms": _times(cpu),
                   "traffic": _plan_traffic(res), "noisy_over_true_worst_seed": noisy_ratio,
                   "noisy_seeds": (3,) + NOISE_SEEDS}
        for k, v in row.items():
            print(f"  {sc:<9} {k:<19} " + ", ".join(f"{p.name} {_f(t)}" for p, t in zip(s.phases, v)))
        print(f"  {sc:<9} noisy / true poses with plans, worst of seeds {(3,) + NOISE_SEEDS}: "
              + ", ".join(f"{p.name} {r:.2f}x" for p, r in zip(s.phases, noisy_ratio) if r is not None))
        d, c = out[sc]["decision_wall_ms"], out[sc]["decision_cpu_ms"]
        print(f"  {sc:<9} fast+plans decision over all {d['n']}: median / p99 {d['median']:.3f} / {d['p99']:.3f} ms "
              f"wall, {c['median']:.3f} / {c['p99']:.3f} ms CPU")
        for name, tr in out[sc]["traffic"].items():
            print(f"  {sc:<9} {name} plan message {tr['plan_bytes']:.0f} B (posture {tr['posture_bytes'] or '-'} B): "
                  f"{tr['plan_bytes_per_s']:.0f} B/s at 10 Hz")
    report["plans"] = out


def min_time_section(report):
    """The minimum-time yardstick per phase (:mod:`rhlf.sim.min_time`), beside section 8's figures."""
    from rhlf.sim.min_time import PhaseProblem, min_time_phase
    print("\n== 9. minimum-time yardstick: the best verified admissible command sequence per phase (an upper bound "
          "on the true minimum), s after the phase start ==")
    out = {}
    for sc in GOAL_SCENARIOS:
        s = load_scenario(sc)
        fast = simulate(s, "fast", duration=s.phases[-1].t1, plans=True)
        for i, p in enumerate(s.phases):
            k0 = int(round(p.t0 / s.dt))
            start = {r: RobotState(Pose(*fast.poses[r][k0]), *(fast.commands[r][k0 - 1] if k0 else (0.0, 0.0)))
                     for r in s.robots}
            prob = PhaseProblem(s, p.t0, p.t1, start)
            upper = prob.verify({f: np.zeros((0, 2)) for f in s.followers})
            r = min_time_phase(prob, p.name, upper_s=upper, warm={f: fast.commands[f][k0:] for f in s.followers},
                               budget_s=90.0)
            row = report.get("plans", {}).get(sc, {}).get("settling", {})
            others = {k: v[i] for k, v in row.items()}
            ratio = (others.get("fast+plans") / r.t_settle) if r.t_settle and others.get("fast+plans") else None
            out[f"{sc}/{p.name}"] = {"min_time": r.t_settle, "solves": r.solves, "tried": r.tried,
                                     "wall_s": r.wall_s, "fast_restarted": upper, "others": others,
                                     "fast_plans_over_min_time": ratio}
            print(f"  {sc:<9} {p.name:<11} min-time {_f(r.t_settle)} ({r.solves} solves, {r.wall_s:.0f} s)  "
                  + "  ".join(f"{k} {_f(v)}" for k, v in others.items())
                  + (f"  fast+plans / min-time {ratio:.2f}x" if ratio else ""))
    report["min_time"] = out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="also write the figures to this JSON file")
    ap.add_argument("--no-robustness", action="store_true", help="skip section 5")
    ap.add_argument("--noise-only", action="store_true", help="only sections 6 and 7 (estimate noise)")
    ap.add_argument("--plans-only", action="store_true",
                    help="only sections 8 and 9 (cooperative plans, minimum-time yardstick; about ten minutes)")
    args = ap.parse_args(argv)
    report = {}
    t0 = time.perf_counter()
    if args.plans_only:
        plans_section(report)
        min_time_section(report)
    elif not args.noise_only:
        timing_section(report)
        metrics_section(report)
        grid_section(report)
        goals_section(report)
        if not args.no_robustness:
            robustness_section(report)
    if not args.plans_only:
        noise_section(report)
        noisy_settling_section(report)
    if not (args.plans_only or args.noise_only):
        plans_section(report)
        min_time_section(report)
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(report, fh, indent=1, default=str)


if __name__ == "__main__":
    main()
