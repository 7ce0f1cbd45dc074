"""Robot parameter profiles: built-in P3-DX and AmigoBot types, and ARIA ``.p`` files.

>>> load_profile("p3dx-sh").sonar_num
16
"""
from __future__ import annotations

import functools
from importlib import resources
from pathlib import Path

from .params import KEYWORDS, ProfileError, load_params_file, parse_params, profile_from_params
from .profile import EXACT_ANGLE_CONV, RobotProfile, SonarPose

__all__ = [
    "EXACT_ANGLE_CONV", "KEYWORDS", "ProfileError", "RobotProfile", "SonarPose", "BUILTIN_NAMES",
    "builtin_base", "load_profile", "load_params_file", "parse_params", "profile_for_subtype",
    "profile_from_params",
]

#: Built-in profile names (the SYNC2 subtype strings of the robots this stack supports).
BUILTIN_NAMES = ("p3dx-sh", "p3dx", "amigo-sh", "amigo")

#: Subtype strings ARIA maps onto another built-in (the TiM-laser AmigoBot variants).
SUBTYPE_ALIASES = {"amigo-sh-tim3xx": "amigo-sh", "amigo-sh-tim5xx": "amigo-sh"}

# Emulated firmware settings per robot type (plausible ARCOS values; see RobotProfile).
_FIRMWARE = {
    "p3dx": dict(firmware_trans_vel_top=2200, firmware_rot_vel_top=360),
    "amigo": dict(firmware_trans_vel_top=1000, firmware_rot_vel_top=300),
}


@functools.lru_cache(maxsize=None)
def _builtin(name: str) -> RobotProfile:
    text = resources.files(__package__).joinpath("data", f"{name}.p").read_text(encoding="latin-1")
    family = "amigo" if name.startswith("amigo") else "p3dx"
    base = RobotProfile(subtype=name, **_FIRMWARE[family])
    return profile_from_params(text, f"built-in {name}", base=base)


def builtin_base(subtype: str) -> RobotProfile:
    """The built-in profile for a subtype (aliases resolved), or generic defaults if there is none."""
    key = SUBTYPE_ALIASES.get(subtype.lower(), subtype.lower())
    if key in BUILTIN_NAMES:
        return _builtin(key)
    return RobotProfile(subtype=subtype)


def profile_for_subtype(subtype: str, robot_name: str | None = None, params_dir: str | Path | None = None) -> RobotProfile:
    """Choose the profile for a robot from its SYNC2 reply, as ARIA does.

    The lowercased subtype selects a built-in; if ``params_dir`` is given, ``<subtype>.p`` and then
    ``<robot name>.p`` found there are laid on top. Raises ProfileError for an unknown subtype with
    no parameter file.
    """
    key = SUBTYPE_ALIASES.get(subtype.lower(), subtype.lower())
    profile = _builtin(key) if key in BUILTIN_NAMES else None
    if params_dir is not None:
        for stem in (subtype.lower(), robot_name):
            path = Path(params_dir) / f"{stem}.p" if stem else None
            if path is not None and path.is_file():
                profile = load_params_file(path, base=profile or RobotProfile(subtype=subtype.lower()))
    if profile is None:
        raise ProfileError(
            f"robot subtype {subtype!r} has no built-in profile ({', '.join(BUILTIN_NAMES)}) "
            "and no parameter file"
        )
    return profile


def load_profile(name_or_path: str | Path) -> RobotProfile:
    """A built-in profile by name (``p3dx-sh``, ``p3dx``, ``amigo-sh``, ``amigo``), or an ARIA ``.p`` file.

    Raises ProfileError for an unknown name or a malformed file (naming file, line and field).
    """
    text = str(name_or_path)
    key = SUBTYPE_ALIASES.get(text.lower(), text.lower())
    if key in BUILTIN_NAMES:
        return _builtin(key)
    path = Path(text)
    if path.suffix == ".p" or path.exists() or "/" in text:
        return load_params_file(path)
    raise ProfileError(f"unknown robot profile {text!r}: use one of {', '.join(BUILTIN_NAMES)} or a path to a .p file")
