"""The layers of the house: each part imports only what lies below it (see the README's layout).

Read from the source with ``ast`` (relative imports resolved), so a forbidden import fails here even if
no test happens to execute the line that makes it.
"""
import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[0] == "tools":
        parts[0] = "aria_tools"
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def imports_of(path: Path) -> set[str]:
    name = module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.add(target)
            found.update(f"{target}.{alias.name}" for alias in node.names)
    return found


def sources(folder: str) -> list[Path]:
    base = ROOT / folder
    return sorted(base.rglob("*.py")) if base.is_dir() else [base]


# (sources, forbidden import prefixes, why)
RULES = [
    ("aria_link/protocol", ["aria_link.link", "aria_link.client", "aria_link.emulator", "serial", "socket",
                            "threading", "rhlf", "aria_tools"], "the codec is pure bytes, no I/O"),
    ("aria_link/profiles", ["aria_link.protocol", "aria_link.link", "aria_link.client", "aria_link.emulator",
                            "serial", "rhlf"], "profiles are numbers"),
    ("aria_link/clock.py", ["aria_link.link", "aria_link.client", "aria_link.emulator", "rhlf"], "clock is shared"),
    ("aria_link/link.py", ["aria_link.client", "aria_link.emulator", "rhlf"], "the link knows ports only"),
    ("aria_link/joystick.py", ["aria_link.protocol", "aria_link.link", "aria_link.client", "aria_link.emulator",
                               "serial", "rhlf"], "the gamepad reader knows input events only, so any layer reuses it"),
    ("aria_link/client", ["aria_link.emulator", "rhlf", "aria_tools"], "the client never imports the emulator"),
    ("aria_link/emulator", ["aria_link.client", "rhlf", "aria_tools"], "the emulator never imports the client"),
    ("rhlf/control", ["rhlf.formation", "rhlf.sim", "rhlf.estimation", "rhlf.runtime"],
     "control math knows nothing of formations, simulation, estimation or the runtime"),
    ("rhlf/formation", ["rhlf.sim", "rhlf.estimation", "rhlf.runtime"], "formations are built on control math only"),
    ("rhlf/estimation", ["rhlf.control.law", "rhlf.control.gains", "rhlf.formation", "rhlf.sim", "rhlf.runtime"],
     "estimation needs poses and angles, not the controller"),
    ("rhlf/sim", ["rhlf.runtime"], "the simulation never imports the runtime"),
    ("rhlf/schema", ["rhlf.control", "rhlf.formation", "rhlf.estimation", "rhlf.sim", "rhlf.vision", "rhlf.runtime",
                     "socket", "threading"],
     "the field readers sit below every reader of outside data (config, bus, camera messages): pure checks"),
    ("rhlf/avoidance", ["rhlf.formation", "rhlf.sim", "rhlf.estimation", "rhlf.runtime"],
     "obstacle avoidance is math on the robot's own echoes and its teammates' positions"),
    ("rhlf/vision", ["aria_link", "rhlf.runtime", "aria_tools", "socket"],
     "the camera workstation's library knows images and the floor: no robot link, no team runtime, no network"),
    ("rhlf/recording", ["aria_link.client", "aria_link.emulator", "aria_link.protocol", "serial"],
     "a recording is written from what the runtime hands it and read back as data: no robot link of its own"),
]
RHLF_MATH = [p for p in sources("rhlf") if not {"runtime", "recording"} & set(p.relative_to(ROOT).parts)]
CASES = [(p, forbidden, why) for folder, forbidden, why in RULES for p in sources(folder)]
CASES += [(p, ["aria_link", "serial", "socket", "aria_tools"], "rhlf's math knows nothing of aria_link")
          for p in RHLF_MATH]
CASES += [(p, ["aria_tools"], "nothing imports the tools") for p in sources("aria_link") + sources("rhlf")]


@pytest.mark.parametrize("path, forbidden, why", CASES, ids=lambda v: str(v.relative_to(ROOT)) if isinstance(v, Path) else None)
def test_layering(path, forbidden, why):
    bad = sorted(i for i in imports_of(path) for f in forbidden if i == f or i.startswith(f + "."))
    assert not bad, f"{path.relative_to(ROOT)} imports {bad}: {why}"


def test_the_rules_see_every_layer():
    assert len(RHLF_MATH) > 5 and any("estimation" in p.parts for p in RHLF_MATH)
    assert all(sources(folder) for folder, _, _ in RULES)
    # and the checker itself resolves relative imports
    assert "aria_link.protocol.framing" in imports_of(ROOT / "aria_link/protocol/commands.py")


#: How a citation of a document outside the repository reads; the project's own docs are the README,
#: hardware.md, docs/ and benchmarks/README.md.
OUTSIDE_CITATION = re.compile(r"\bthe notes\b|\bnotes'|\breference \d|protocol reference|see the reference|"
                              r"the reference's (emulator|handshake|table|example)|\bissue \d+", re.IGNORECASE)


def test_code_and_docs_cite_only_the_repository():
    files = [p for f in ("aria_link", "rhlf", "tools", "tests", "benchmarks", "examples") for p in sources(f)]
    files += [ROOT / "README.md", ROOT / "hardware.md", ROOT / "benchmarks/README.md", *(ROOT / "docs").glob("*.md")]
    bad = [f"{p.relative_to(ROOT)}:{n}: {line.strip()}" for p in files if p.exists() and p != Path(__file__)
           for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1) if OUTSIDE_CITATION.search(line)]
    assert not bad, "cite the repository's own docs (README, hardware.md, docs/) instead:\n" + "\n".join(bad)


def test_clocks_are_asked_whether_they_are_virtual():
    """The Clock protocol (aria_link/clock.py) has ``is_virtual`` and ``real_timeout``: no guessing by getattr."""
    guess = re.compile(r"getattr\([^)]*[\"'](is_virtual|real_timeout)[\"']")
    bad = [f"{p.relative_to(ROOT)}:{n}" for f in ("aria_link", "rhlf", "tools") for p in sources(f)
           for n, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1) if guess.search(line)]
    assert not bad, "use clock.is_virtual / clock.real_timeout:\n" + "\n".join(bad)
