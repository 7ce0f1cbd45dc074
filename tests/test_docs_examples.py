"""The examples in README.md and docs/ run as written, so the pages cannot drift from the code.

A fenced block whose info string is exactly ``python`` is executed (the blocks of one page in order, in one
namespace, as a reader pasting them into one interpreter would); one whose info string is exactly ``sh`` is run
as a bash script with ``set -euo pipefail`` and must exit 0. Both run in a fresh temporary folder holding links
to the repository's ``examples/`` and ``docs/``. Blocks that need hardware, a network or minutes are marked
``python skip`` / ``sh skip`` (GitHub still highlights them by the first word); every other info string
(``toml``, ``json``, ``text``, ``console``) is documentation only.
"""
from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```([^\n`]*)\n(.*?)^```\s*$", re.M | re.S)
SCRIPT_TIMEOUT_S = 300.0
KILL_BACKGROUND_JOBS = "trap 'kill $(jobs -p) 2>/dev/null || true' EXIT\n"


@dataclass(frozen=True)
class Block:
    page: Path
    line: int
    kind: str
    code: str

    @property
    def where(self) -> str:
        return f"{self.page.relative_to(ROOT)}:{self.line}"


def blocks(page: Path) -> list[Block]:
    """The runnable blocks of one page, in order."""
    text = page.read_text(encoding="utf-8")
    found = []
    for match in FENCE.finditer(text):
        info = match.group(1).strip()
        if info in ("python", "sh"):
            line = text.count("\n", 0, match.start()) + 2
            found.append(Block(page, line, info, match.group(2)))
    return found


def _workdir(tmp_path: Path) -> Path:
    for name in ("examples", "docs"):
        (tmp_path / name).symlink_to(ROOT / name)
    return tmp_path


def _run_python(block: Block, namespace: dict) -> None:
    code = compile(block.code, block.where, "exec")
    exec(code, namespace)  # noqa: S102 - the documentation's own examples


def _run_sh(block: Block, cwd: Path) -> None:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.setdefault("MPLBACKEND", "Agg")
    script = "set -euo pipefail\n" + KILL_BACKGROUND_JOBS + block.code
    proc = subprocess.Popen(["bash", "-c", script], cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=SCRIPT_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        pytest.fail(f"{block.where}: still running after {SCRIPT_TIMEOUT_S:.0f} s\n{out[-4000:]}")
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # background jobs a script left behind
        except ProcessLookupError:
            pass
    assert proc.returncode == 0, f"{block.where}: exit status {proc.returncode}\n{out[-4000:]}"


PAGES_WITH_EXAMPLES = [p for p in PAGES if blocks(p)]


@pytest.mark.realtime
@pytest.mark.parametrize("page", PAGES_WITH_EXAMPLES, ids=lambda p: str(p.relative_to(ROOT)))
def test_page_examples_run(page: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    if shutil.which("bash") is None:
        pytest.fail("bash is needed to run the shell examples")
    cwd = _workdir(tmp_path)
    monkeypatch.chdir(cwd)
    namespace: dict = {"__name__": "__docs__"}
    for block in blocks(page):
        if block.kind == "python":
            _run_python(block, namespace)
        else:
            _run_sh(block, cwd)


def test_every_page_is_linked_from_the_readme() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    missing = [p.name for p in sorted((ROOT / "docs").glob("*.md")) if f"docs/{p.name}" not in readme]
    assert not missing, f"docs pages the README does not link: {missing}"


def test_the_runner_finds_blocks_and_skips_marked_ones(tmp_path: Path) -> None:
    page = tmp_path / "page.md"
    page.write_text("text\n```python\nx = 1\n```\n```python skip\nraise SystemExit\n```\n"
                    "```sh\necho hi\n```\n```toml\na = 1\n```\n", encoding="utf-8")
    found = [(b.kind, b.code, b.line) for b in blocks(page)]
    assert found == [("python", "x = 1\n", 3), ("sh", "echo hi\n", 9)]
