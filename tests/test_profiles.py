"""Robot profiles: the built-ins, ARIA-format .p text, and clear errors for bad names and files."""
import math

import pytest

from aria_link.profiles import (
    BUILTIN_NAMES, ProfileError, load_profile, profile_for_subtype, profile_from_params,
)


@pytest.mark.parametrize("name", BUILTIN_NAMES)
def test_every_builtin_loads_with_what_driver_and_emulator_use(name):
    p = load_profile(name)
    assert p.subtype == name and p.robot_class == "Pioneer"
    assert p.sonar_num == len(p.sonars) == (16 if name.startswith("p3dx") else 8)
    assert p.vel2_divisor == 20 and p.switch_to_baud_rate == 38400
    assert p.wheel_base_m > 0.1 and p.max_velocity_mps > 0.5 and p.max_rot_velocity_radps > 1
    assert p.firmware_trans_vel_max > 0 and p.firmware_rot_vel_max > 0 and p.firmware_watchdog_ms == 2000
    assert p.sip_cycle_s == pytest.approx(0.1)


def test_builtin_values_match_the_reference():
    p3dx, amigo = load_profile("p3dx"), load_profile("amigo")
    assert p3dx.dist_conv_factor == 0.485 and p3dx.vel_conv_factor == 1.0
    assert amigo.dist_conv_factor == 0.5083 and amigo.vel_conv_factor == 0.6154
    assert load_profile("p3dx-sh").max_velocity == 2200 and load_profile("amigo-sh").max_velocity == 1000
    s9 = load_profile("p3dx-sh").sonars[9]
    assert (s9.x, s9.y, s9.th) == pytest.approx((-0.203, -0.119, math.radians(-130)))
    s6 = load_profile("amigo-sh").sonars[6]
    assert (s6.x, s6.y, s6.th) == pytest.approx((-0.146, -0.058, math.radians(-145)))


ARIA_TEXT = """\
;SectionFlags for:
Section General settings
;  Robot parameter file
Class Pioneer            ; general type of robot
Subclass p3dx-sh         ; specific type of robot
RobotRadius 260          ; radius in mm
MaxVelocity 1500         ; absolute maximum mm / sec
SwitchToBaudRate 57600
LaserType lms2xx         ; a keyword this stack does not use
Section Sonar parameters
SonarNum 2               ; Number of sonars on the robot.
;  SonarUnit <sonarNumber> <x position, mm> <y position, mm> <heading of disc, degrees> <MTX board> <MTX unit>
SonarUnit 0 69 136 90 1 1
SonarUnit 1 114	119 50
"""


def test_aria_format_text_with_comments_sections_and_sonar_lines(tmp_path):
    path = tmp_path / "mybot.p"
    path.write_text(ARIA_TEXT)
    p = load_profile(path)
    assert p.robot_radius == 260 and p.max_velocity == 1500 and p.switch_to_baud_rate == 57600
    assert p.sonar_num == 2 and [s.x for s in p.sonars] == pytest.approx([0.069, 0.114])
    assert p.sonars[1].th == pytest.approx(math.radians(50))
    assert p.extra["LaserType"] == "lms2xx"
    # laid over the p3dx-sh built-in: what the file does not say comes from it
    assert p.diff_conv_factor == 0.0056 and p.robot_width == 425
    assert p.source == str(path)


@pytest.mark.parametrize("line, words", [
    ("HasMoveCommand maybe", ["mybot.p:2", "HasMoveCommand", "true or false"]),
    ("RobotRadius wide", ["mybot.p:2", "RobotRadius", "float"]),
    ("MaxVelocity", ["mybot.p:2", "MaxVelocity", "no value"]),
    ("SonarUnit 0 69 136", ["mybot.p:2", "SonarUnit", "number x y heading"]),
    ("SonarUnit zero 1 2 3", ["mybot.p:2", "SonarUnit", "integer"]),
    ("SwitchToBaudRate 38400.5", ["mybot.p:2", "SwitchToBaudRate", "int"]),
])
def test_malformed_files_name_file_line_and_field(tmp_path, line, words):
    path = tmp_path / "mybot.p"
    path.write_text("Subclass p3dx-sh\n" + line + "\n")
    with pytest.raises(ProfileError) as info:
        load_profile(path)
    for word in words:
        assert word in str(info.value)


def test_sonar_lines_must_cover_sonar_num(tmp_path):
    path = tmp_path / "gaps.p"
    path.write_text("Subclass p3dx-sh\nSonarNum 3\nSonarUnit 0 1 2 3\nSonarUnit 2 1 2 3\n")
    with pytest.raises(ProfileError, match=r"gaps.p: SonarNum is 3 but SonarUnit lines lack \[1\]"):
        load_profile(path)


def test_unknown_name_and_missing_file():
    with pytest.raises(ProfileError, match="unknown robot profile 'p4dx'.*p3dx-sh"):
        load_profile("p4dx")
    with pytest.raises(ProfileError, match="nowhere.p: cannot read"):
        load_profile("/nowhere.p")


def test_profile_chosen_from_sync2_subtype(tmp_path):
    assert profile_for_subtype("P3DX-SH").subtype == "p3dx-sh"  # ARIA lowercases the subtype
    assert profile_for_subtype("amigo-sh-tim3xx").subtype == "amigo-sh"
    with pytest.raises(ProfileError, match="robot subtype 'seekur'"):
        profile_for_subtype("seekur")
    (tmp_path / "Rover7.p").write_text("Subclass p3dx-sh\nMaxVelocity 900\n")
    chosen = profile_for_subtype("p3dx-sh", robot_name="Rover7", params_dir=tmp_path)
    assert chosen.max_velocity == 900 and chosen.sonar_num == 16


def test_text_without_subclass_on_generic_base():
    with pytest.raises(ProfileError, match="no Subclass"):
        profile_from_params("RobotRadius 100\n", "x.p")
