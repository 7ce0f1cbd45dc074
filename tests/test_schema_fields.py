"""The shared field readers: every error names the field's path and what is wrong; good values come back typed."""
import math

import pytest

from rhlf.schema import fields
from rhlf.schema.fields import FieldError


@pytest.mark.parametrize("read, text", [
    (lambda: fields.number("1", "team.stale_after_s"), "team.stale_after_s: must be a number, got '1'"),
    (lambda: fields.number(True, "x"), "x: must be a number, got True"),
    (lambda: fields.number(math.inf, "body.x"), "body.x: must be finite, got inf"),
    (lambda: fields.number(0, "camera.frame_rate_hz", positive=True), "camera.frame_rate_hz: must be > 0, got 0"),
    (lambda: fields.number(-0.5, "camera.latency_s", lo=0.0), "camera.latency_s: must be >= 0, got -0.5"),
    (lambda: fields.integer(70000, "camera.udp_port", lo=1, hi=65535),
     "camera.udp_port: must be an integer in [1, 65535], got 70000"),
    (lambda: fields.integer(1.5, "seq", lo=0), "seq: must be an integer >= 0, got 1.5"),
    (lambda: fields.string("", "robots.R2.port"), "robots.R2.port: must be a non-empty string, got ''"),
    (lambda: fields.string("x" * 65, "robot", limit=64), "robot: must be a non-empty string of at most 64 characters"),
    (lambda: fields.ident("R 1", "sender"), "sender: must be an id of 1-64 characters [A-Za-z0-9_.-], got 'R 1'"),
    (lambda: fields.choice("turbo", "scenario.gains", ("constant", "paper", "fast")),
     "scenario.gains: must be one of constant, paper, fast; got 'turbo'"),
    (lambda: fields.boolean("yes", "calibration.enabled"), "calibration.enabled: must be true or false, got 'yes'"),
    (lambda: fields.table([], "team"), "team: must be a table, got list"),
    (lambda: fields.known_keys({"colour": 1}, {"name"}, "team"), "team.colour: unknown key (allowed: name)"),
    (lambda: fields.numbers([0.1, -1, 0.1], "body.std", 3, lo=0.0), "body.std[1]: must be >= 0, got -1"),
    (lambda: fields.numbers([1], "body.limits", 4), "body.limits: must be a list of 4 numbers, got [1]"),
    (lambda: fields.matrix([[1, 0], [0, 1]], "cov", 3), "cov: must be a 3x3 list of rows"),
    (lambda: fields.matrix([[1, 0], [0, "a"]], "cov", 2), "cov[1][1]: must be a number, got 'a'"),
])
def test_errors_name_the_path_and_the_problem(read, text):
    with pytest.raises(FieldError) as err:
        read()
    assert str(err.value).startswith(text)
    assert err.value.path == text.split(": ", 1)[0]


def test_good_values_come_back_typed():
    assert fields.number(3, "x") == 3.0 and isinstance(fields.number(3, "x"), float)
    assert fields.numbers([1, 2.5], "m", 2) == (1.0, 2.5)
    assert fields.matrix(((1, 0), (0, 2)), "cov", 2) == ((1.0, 0.0), (0.0, 2.0))
    assert fields.integer(7, "seed", lo=0) == 7 and fields.ident("ceiling-1", "id") == "ceiling-1"
    assert fields.string("", "reason", empty=True) == ""
    assert fields.join("robots", "R2") == "robots.R2" and fields.join("body.std", 1) == "body.std[1]"
    assert fields.join("", "team") == "team"
