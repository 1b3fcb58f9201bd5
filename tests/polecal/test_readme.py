"""Every command block of README.md runs as written.

Each fenced ``sh`` block is run with bash, line after line (``set -e``: the first failing line
fails the block), in the order of the README, all in one fresh working folder — a user following
the README in one terminal. ``.venv`` there is the virtual environment under test, so the
README's ``. .venv/bin/activate`` works as typed, and its ``bin`` is first on PATH. (A developer's
environment without polecal installed gets a ``polecal`` that runs ``python -m polecal`` from
PYTHONPATH instead; under CI the installed console script must be there.)

Not run: the set-up blocks after ``<!-- ci:main -->`` / ``<!-- ci:test -->`` (CI runs exactly
those), and a block after ``<!-- not-run: REASON -->`` (hardware it needs), listed as skipped
with the reason.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.paths import REPO_ROOT

README = REPO_ROOT / "README.md"
FENCE = re.compile(r"^```(sh|bash|shell)\s*$")
MARKER = re.compile(r"^<!--\s*(ci:main|ci:test|not-run:\s*(?P<reason>.+?))\s*-->$")
BLOCK_TIMEOUT_S = 240


@dataclass(frozen=True)
class Block:
    line: int       # README line of the opening fence (1-based)
    text: str
    marker: str | None  # "ci:main", "ci:test", "not-run: REASON" or None
    reason: str | None = None

    @property
    def name(self) -> str:
        return f"README.md:{self.line}"


def readme_blocks(text: str) -> list[Block]:
    """The shell blocks of ``text`` with the marker comment on the nearest line above, if any."""
    lines = text.splitlines()
    blocks, i = [], 0
    while i < len(lines):
        if not FENCE.match(lines[i]):
            i += 1
            continue
        start = i
        end = next((j for j in range(i + 1, len(lines)) if lines[j].startswith("```")), None)
        assert end is not None, f"README.md:{start + 1}: the block is not closed"
        above = next((lines[j].strip() for j in range(start - 1, -1, -1) if lines[j].strip()), "")
        marker = MARKER.match(above)
        blocks.append(Block(start + 1, "\n".join(lines[start + 1:end]) + "\n",
                            marker.group(1) if marker else None, marker.group("reason") if marker else None))
        i = end + 1
    return blocks


BLOCKS = readme_blocks(README.read_text(encoding="utf-8"))
RUN = [b for b in BLOCKS if b.marker is None]
NOT_RUN = [b for b in BLOCKS if b.marker is not None and b.marker.startswith("not-run")]


def test_the_parser_finds_the_set_up_blocks_and_the_markers():
    sample = ("<!-- ci:main -->\n```sh\na\n```\n\ntext\n```sh\nb\nc\n```\n"
              "<!-- not-run: needs hardware -->\n\n```bash\nd\n```\n```python\ne\n```\n")
    assert readme_blocks(sample) == [Block(2, "a\n", "ci:main"), Block(7, "b\nc\n", None),
                                     Block(13, "d\n", "not-run: needs hardware", "needs hardware")]
    markers = [b.marker for b in BLOCKS]
    assert "ci:main" in markers and "ci:test" in markers and len(RUN) >= 3


@pytest.fixture(scope="module")
def shell(tmp_path_factory) -> tuple[Path, dict]:
    """A fresh folder holding ``.venv`` (the environment under test, sys.prefix), and the
    environment its commands run in."""
    folder = tmp_path_factory.mktemp("readme")
    (folder / ".venv").symlink_to(sys.prefix, target_is_directory=True)
    path = [str(Path(sys.prefix) / "bin")]
    if not (Path(sys.prefix) / "bin" / "polecal").exists():
        assert os.environ.get("CI") != "true", f"polecal is not installed in {sys.prefix}"
        shim = tmp_path_factory.mktemp("bin")
        (shim / "polecal").write_text(f'#!/bin/sh\nexec "{sys.executable}" -m polecal "$@"\n')
        (shim / "polecal").chmod(0o755)
        path.append(str(shim))
    return folder, {**os.environ, "PATH": os.pathsep.join([*path, os.environ.get("PATH", "")])}


@pytest.mark.timeout(BLOCK_TIMEOUT_S + 30)
@pytest.mark.parametrize("block", RUN, ids=[b.name for b in RUN])
def test_the_readme_block_runs_as_written(block, shell):
    workdir, env = shell
    result = subprocess.run(["bash", "-e", "-x", "-c", block.text], cwd=workdir, env=env, capture_output=True,
                            text=True, timeout=BLOCK_TIMEOUT_S, stdin=subprocess.DEVNULL)
    assert result.returncode == 0, (f"{block.name} failed (exit {result.returncode}); the lines it ran, and "
                                    f"the output:\n{result.stderr[-4000:]}\n{result.stdout[-2000:]}")


def test_the_blocks_marked_not_run_are_listed():
    """Skipped, naming each block not run and why (pytest -ra prints it); passes when there are none."""
    for block in NOT_RUN:
        assert block.reason and block.text.strip(), f"{block.name}: a not-run block needs a reason and a command"
    if NOT_RUN:
        pytest.skip("README blocks not run: " + "; ".join(
            f"{b.name} ({b.reason}): {b.text.strip().splitlines()[0]}" for b in NOT_RUN))
