"""The camera-fix message format: round trip and rejection of malformed or unknown-version messages."""

from __future__ import annotations

import json
import math

import pytest

from rhlf.estimation.camera_msg import (
    MAX_MESSAGE_BYTES,
    CameraFixMessage,
    CameraMessageError,
    decode_fix,
    encode_fix,
)

FULL = CameraFixMessage(
    robot="follower1",
    t_image_s=1765550000.125,
    x_m=1.234,
    y_m=-0.502,
    theta_rad=0.1047,
    cov=((1e-4, 0.0, 1e-6), (0.0, 1e-4, 0.0), (1e-6, 0.0, 3e-4)),
    seq=42,
    source="ceiling-1",
)


def good_doc(**over):
    doc = {"type": "rhlf.camera_fix", "version": 1, "robot": "r1", "t_image": 12.5, "x": 1.0, "y": 2.0}
    doc.update(over)
    return doc


def test_round_trip_full_and_minimal():
    assert decode_fix(encode_fix(FULL)) == FULL
    minimal = CameraFixMessage("r1", 12.5, 1.0, 2.0)
    data = encode_fix(minimal)
    assert decode_fix(data) == minimal
    assert json.loads(data) == good_doc()
    xy = CameraFixMessage("r1", 0.0, 1.0, 2.0, cov=((1e-4, 0.0), (0.0, 2e-4)))
    assert decode_fix(encode_fix(xy)) == xy
    assert decode_fix(encode_fix(FULL).decode()) == FULL  # str accepted too


def test_doc_example_parses():
    example = (
        '{"type": "rhlf.camera_fix", "version": 1, "robot": "follower1", "t_image": 1765550000.125,'
        ' "x": 1.234, "y": -0.502, "theta": 0.1047,'
        ' "cov": [[1e-4, 0, 0], [0, 1e-4, 0], [0, 0, 3e-4]], "seq": 42, "source": "ceiling-1"}'
    )
    m = decode_fix(example)
    assert (m.robot, m.seq, m.theta_rad) == ("follower1", 42, 0.1047)


def test_unknown_fields_are_ignored_and_null_optional_fields_mean_absent():
    m = decode_fix(json.dumps(good_doc(extra={"a": 1}, theta=None, cov=None)))
    assert m.theta_rad is None and m.cov is None


@pytest.mark.parametrize(
    "data, reason",
    [
        (b"\xff\xfe", "UTF-8"),
        (b"{not json", "JSON"),
        (b"[1, 2]", "object"),
        (json.dumps(good_doc(type="other")), "type"),
        (json.dumps(good_doc(version=2)), "unknown version 2"),
        (json.dumps(good_doc(version="1")), "version"),
        (json.dumps({k: v for k, v in good_doc().items() if k != "x"}), "x: missing"),
        (json.dumps(good_doc(x="1.0")), "x: must be a number"),
        (json.dumps(good_doc(y=True)), "y: must be a number"),
        ('{"type":"rhlf.camera_fix","version":1,"robot":"r","t_image":NaN,"x":1,"y":2}', "NaN"),
        ('{"type":"rhlf.camera_fix","version":1,"robot":"r","t_image":1e400,"x":1,"y":2}', "finite"),
        (json.dumps(good_doc(t_image=math.inf)), "Infinity"),
        (json.dumps(good_doc(robot="")), "robot"),
        (json.dumps(good_doc(robot=7)), "robot"),
        (json.dumps(good_doc(robot="x" * 65)), "robot"),
        (json.dumps(good_doc(seq=-1)), "seq"),
        (json.dumps(good_doc(seq=1.5)), "seq"),
        (json.dumps(good_doc(theta=0.1, cov=[[1, 0], [0, 1]])), "3x3"),
        (json.dumps(good_doc(cov=[[1, 0, 0], [0, 1, 0], [0, 0, 1]])), "2x2"),
        (json.dumps(good_doc(cov=[[1, 0.5], [0, 1]])), "symmetric"),
        (json.dumps(good_doc(cov=[[1, 2], [2, 1]])), "positive definite"),
        (json.dumps(good_doc(cov="big")), "rows"),
        (b" " * (MAX_MESSAGE_BYTES + 1), "bytes"),
    ],
)
def test_malformed_messages_are_rejected_with_a_reason(data, reason):
    with pytest.raises(CameraMessageError, match=reason):
        decode_fix(data)


def test_encode_refuses_invalid_fixes():
    with pytest.raises(CameraMessageError):
        CameraFixMessage("r1", math.nan, 0.0, 0.0)
    with pytest.raises(CameraMessageError):
        CameraFixMessage("r1", 0.0, 0.0, 0.0, theta_rad=None, cov=((1.0, 0.0, 0.0),) * 3)
    assert issubclass(CameraMessageError, ValueError)
