"""``rhlf view``'s live channels as a Foxglove WebSocket client sees them, fed by an in-process team bus: the floor
view's ``/scene`` carries the robots' bodies (from their postures) and a follower's desired posture (from its
telemetry), as the recording's ``/scene`` does."""
from __future__ import annotations

import time
from types import SimpleNamespace

import pytest

pytest.importorskip("foxglove")
pytest.importorskip("websockets.sync.client")

from rhlf.runtime.bus import InProcessBus, InProcessHub  # noqa: E402
from rhlf.runtime.messages import Message, posture_body, telemetry_control, telemetry_sip  # noqa: E402

from foxglove_client import FoxgloveClient  # noqa: E402

pytestmark = pytest.mark.realtime       # a WebSocket server and client on loopback


def _row(x_d: float) -> dict:
    return {"t": 4.0, "e_x": 0.01, "e_y": -0.02, "e_theta": 0.003, "k_x": 0.8, "k_theta": 2.0, "k_y": 4.0,
            "x_d": x_d, "y_d": 0.5, "theta_d": 0.1, "v_d": 0.3, "w_d": 0.0}


def _sip():
    return SimpleNamespace(t=5.0, pose=(1.0, 0.0, 0.0), v=0.3, w=0.0, left_wheel=0.3, right_wheel=0.3,
                           battery=12.7, stalled=False, motors_enabled=True, estop=False, sonar=(0.5,) * 8)


def _scene_entities(client: FoxgloveClient) -> set[str]:
    return {e["id"] for m in client.messages.get("/scene", []) for e in m["entities"]}


def test_a_websocket_client_of_the_live_view_sees_the_desired_postures_on_the_scene():
    from rhlf.recording.live import LiveView
    hub = InProcessHub()
    agent, viewer_bus = InProcessBus(hub, "rhlf/t"), InProcessBus(hub, "rhlf/t")
    view = LiveView(viewer_bus, port=0)
    seq = 0
    try:
        with FoxgloveClient(f"ws://127.0.0.1:{view.port}", keep=("/scene", "/R2/desired")) as client:
            def seen() -> bool:
                return {"R2/body", "R2/desired"} <= _scene_entities(client) and "/R2/desired" in client.messages

            deadline = time.monotonic() + 30.0
            # a channel's first messages may go out before the client has subscribed to it: the team keeps talking
            while not client.wait_for(seen, 0.1):
                assert time.monotonic() < deadline, f"the scene's entities: {sorted(_scene_entities(client))}"
                seq += 2
                agent.publish(Message("posture", "R2", seq, 5.0, posture_body("R2", 5.0, 1.0, 0.0, 0.0, 0.3, 0.0)))
                body = {"robot": "R2", "control": telemetry_control("follower", "running", "", 0.3, 0.0, 0.3, 0.0,
                                                                    _row(1.25)), "sip": telemetry_sip(_sip())}
                agent.publish(Message("telemetry", "R2", seq + 1, 5.0, body))
        desired = [e for m in client.messages["/scene"] for e in m["entities"] if e["id"] == "R2/desired"]
        pose = desired[-1]["cubes"][0]["pose"]["position"]
        assert (pose["x"], pose["y"]) == (1.25, 0.5), "the outline sits on the follower's desired posture"
        assert client.schemas["/scene"] == "foxglove.SceneUpdate"
        assert client.messages["/R2/desired"][-1]["pose"]["position"]["x"] == 1.25
    finally:
        view.close()
