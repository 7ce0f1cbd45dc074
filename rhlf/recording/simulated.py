"""``rhlf simulate --record FILE``: the in-process simulation's run as a recording (no link, no bus, no camera).

Team time is schedule time. Per sample and robot: ``/NAME/control`` (the run log's row: the exact pose, the
command, a follower's tracking error, gains and desired posture and motion), ``/NAME/pose``, ``/NAME/desired``,
``/tf`` and ``/scene``, the channels of :mod:`rhlf.recording.tap` with the same schemas, so ``rhlf plot``,
``rhlf export`` and the viewer's layout take it as any run's.
"""
from __future__ import annotations

from pathlib import Path

from rhlf.runtime.messages import control_fields

from .meta import run_metadata
from .schemas import desired_pose, frame_transform, pose_in_frame, robot_entity, scene_update
from .writer import McapRecorder


def _follower_rows(result) -> dict[str, dict[float, dict]]:
    out: dict[str, dict[float, dict]] = {}
    for name, lg in result.logs.items():
        a = lg.arrays()
        rows = {}
        for k, t in enumerate(a["t"]):
            e, g, d = a["e"][k], a["gains"][k], a["desired"][k]
            rows[round(float(t), 9)] = {"e_x": e[0], "e_y": e[1], "e_theta": e[2], "k_x": g[0], "k_theta": g[1],
                                        "k_y": g[2], "x_d": d[0], "y_d": d[1], "theta_d": d[2], "v_d": a["v_d"][k],
                                        "w_d": a["w_d"][k], "decision_time_s": a["decision_time_s"][k]}
        out[name] = rows
    return out


def record_simulation(result, path: str | Path, scenario_ref: str) -> Path:
    """Write ``result`` (:class:`rhlf.sim.simulator.SimResult`) as a recording; ``scenario_ref`` is the scenario's
    name or file, as ``rhlf simulate`` was given it."""
    sc = result.scenario
    rec = McapRecorder(path, queue_messages=1 << 30)      # offline: nothing may be dropped
    rec.metadata("run", run_metadata("simulate", scenario_ref, result.gains, result.bearing.value, sc.dt,
                                     f"simulation: {sc.name}, {result.gains} gains"))
    follow = _follower_rows(result)
    names = list(result.poses)
    try:
        for k, t in enumerate(result.t):
            t = float(t)
            entities = []
            for i, name in enumerate(names):
                x, y, th = (float(c) for c in result.poses[name][k])
                v, w = (float(c) for c in result.commands[name][k])
                v_m, w_m = (float(c) for c in result.commands[name][k - 1]) if k else (0.0, 0.0)
                fields = {"t": t, "x": x, "y": y, "theta": th, "x_true": x, "y_true": y, "theta_true": th,
                          **follow.get(name, {}).get(round(t, 9), {})}
                row = {"t": t, **control_fields("follower" if name in follow else "leader", "running", "", v_m, w_m,
                                                v, w, fields)}
                rec.write(f"/{name}/control", "rhlf.Control", t, row)
                rec.write(f"/{name}/pose", "foxglove.PoseInFrame", t, pose_in_frame(t, x, y, th))
                rec.write("/tf", "foxglove.FrameTransform", t, frame_transform(t, name, x, y, th))
                entities.append(robot_entity(t, name, i, x, y, th))
                desired = desired_pose(row)
                if desired is not None:
                    rec.write(f"/{name}/desired", "foxglove.PoseInFrame", t, pose_in_frame(t, *desired))
                    entities.append(robot_entity(t, name, i, *desired, "desired"))
            rec.write("/scene", "foxglove.SceneUpdate", t, scene_update(entities))
    finally:
        rec.close()
    return rec.path
