"""``rhlf simulate SCENARIO``: run a scenario in the in-process simulator and print the metrics of docs/control.md."""
from __future__ import annotations

import argparse
import json

from rhlf.control.gains import GAIN_MODES
from rhlf.control.geometry import BearingFrame
from rhlf.formation.scenario import builtin_names, load_scenario
from rhlf.runtime.bodies import scenario_bodies
from rhlf.sim.metrics import settle_text
from rhlf.sim.simulator import simulate

from .common import seconds
from .exits import UsageError
from .rhlf_recording import require_record_extra


def register(subparsers) -> None:
    """Add the ``simulate`` subcommand."""
    p = subparsers.add_parser("simulate", help="simulate a formation scenario and print its metrics",
                              description="Simulate a scenario (built-in name or TOML path) and print per follower "
                                          "and phase the settling times of |e_y| < 0.02 m and |e| < 0.05 (s after "
                                          "the phase's start; or never, not settled (run ended), not reached), "
                                          "the integral of |e|^2, the gain ranges and the gain decision time. A "
                                          "scenario with walls runs every robot under its safety layer from its "
                                          "own sonar and adds contacts, formation switches and clearances.")
    p.add_argument("scenario", help=f"built-in ({', '.join(builtin_names())}) or a .toml file")
    p.add_argument("--gains", choices=GAIN_MODES, default="fast",
                   help="gain mode (default: fast, this project's design; rhlf demo defaults to paper because it "
                        "reproduces the paper's experiments as printed)")
    p.add_argument("--bearing", choices=[b.value for b in BearingFrame], default=None,
                   help="SBOS bearing frame (default: the scenario's, normally 'leader')")
    p.add_argument("--duration", type=seconds, default=None, metavar="S",
                   help="run length in s (default: the scenario's)")
    p.add_argument("--plans", action="store_true",
                   help="the robots exchange cooperative plans (docs/control.md): followers predict their leaders "
                        "along them instead of at constant velocity")
    p.add_argument("--teleop", action="store_true",
                   help="with --plans: the leader's plan is only its current command, as when it is teleoperated")
    p.add_argument("--json", action="store_true", help="print one JSON document instead of a table")
    p.add_argument("--record", metavar="FILE", default=None,
                   help="also write the run as an MCAP recording (needs the record extra; docs/recording.md)")
    p.set_defaults(func=run)


def format_table(doc: dict) -> str:
    """Human-readable rendering of a metrics document."""
    lines = [f"scenario {doc['scenario']}  gains {doc['gains']}  bearing {doc['bearing']}  plans {doc['plans']}",
             "settling times: s after the start of each phase, until the error stays below the threshold"]
    for name, f in doc["followers"].items():
        ky = f"  k_y {f['k_y'][0]:g}..{f['k_y'][1]:g}" if "k_y" in f else ""
        lines.append(f"{name}: integral |e|^2 dt = {f['ie2']:.4f} m^2 s   k_x {f['k_x'][0]:g}..{f['k_x'][1]:g}  "
                     f"k_theta {f['k_theta'][0]:g}..{f['k_theta'][1]:g}{ky}")
        for ph in f["phases"]:
            lines.append(f"   {ph['name']:<12} [{ph['t0']:g}, {ph['t1']:g}) s   |e_y|<0.02: {settle_text(ph, 't_ey')}"
                         f"   |e|<0.05: {settle_text(ph, 't_e')}")
    if "world" in doc:
        lines += world_lines(doc["world"])
    dt = doc["decision_time_s"]
    if dt["median"] is not None:
        lines.append(f"gain decision time: median {dt['median'] * 1e3:.3f} ms, max {dt['max'] * 1e3:.3f} ms")
    return "\n".join(lines)


def world_lines(w: dict) -> list[str]:
    """The walls' part of the table: contacts, formation switches, clearances and the safety layer's work."""
    contacts = ", ".join(f"{a}-{b} at {t:g} s" for t, a, b in w["contacts"]) or "none"
    switches = ", ".join(f"{name} at {t:g} s" for t, name in w["switches"]) or "none"
    fmt = lambda v: "-" if v is None else f"{v:.3f}"   # noqa: E731
    lines = [f"contacts: {contacts}", f"switches from the robots' room reports: {switches}",
             "per robot: least clearance to anything (m); least gap ahead beyond the stop distance to a wall (m) "
             "and to a teammate (m); safety-layer episodes"]
    for r, c in w["clearance_m"].items():
        lines.append(f"   {r}: {fmt(c)}; {fmt(w['stop_margin_m'][r])}, {fmt(w['teammate_stop_margin_m'][r])}; "
                     f"{len(w['avoidance'][r])}")
    return lines


def run(args: argparse.Namespace) -> int:
    """Handler of ``rhlf simulate``."""
    try:
        scenario = load_scenario(args.scenario)
    except FileNotFoundError as exc:  # a scenario that is not there is a bad argument
        raise UsageError(str(exc)) from exc
    if args.teleop and not args.plans:
        raise UsageError("--teleop needs --plans (it says what the leader's plan holds)")
    if args.record:
        require_record_extra()
    bodies = scenario_bodies(scenario) if scenario.walls or scenario.narrow else None
    result = simulate(scenario, args.gains, args.bearing, args.duration, plans=args.plans, teleop=args.teleop,
                      bodies=bodies)
    doc = result.document()
    doc["plans"] = ("current command" if args.teleop else "program") if args.plans else "none"
    if args.record:
        from rhlf.recording.simulated import record_simulation
        record_simulation(result, args.record, args.scenario)
    print(json.dumps(doc) if args.json else format_table(doc))
    return 0
