"""Session checks shared by the whole suite.

The suite leaves ``git status`` clean: tests write only into ``tmp_path``. When the tests run from
a git checkout, the status is taken at the start of the session and again at its end; a file the
run created, changed or deleted fails the session, naming the files.

Run in parallel (``-n 2 --dist loadgroup``, pytest-xdist; README's test command), the tests that drive
devices in real time — serial ports on pseudo-terminals, emulators, the deck's terminal UI, a README
block that logs — share one worker and run there in turn (:data:`REAL_TIME`), so that two of them never
compete for the processor their timing needs; the other workers take the rest.
"""

from __future__ import annotations

import hashlib
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
_STATUS_KEY = pytest.StashKey[dict]()


def git_status(root: Path = ROOT) -> dict[str, tuple[str, str]] | None:
    """``path → (porcelain status, content digest)`` of every file ``git status`` lists, or None
    outside a git checkout. The digest tells a further edit of a file already modified."""
    if shutil.which("git") is None or not (root / ".git").exists():
        return None
    result = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "-z", "--untracked-files=all"],
                            capture_output=True)
    if result.returncode != 0:
        return None
    entries = result.stdout.decode(errors="surrogateescape").split("\0")
    status = {}
    i = 0
    while i < len(entries):
        entry = entries[i]
        i += 1
        if not entry:
            continue
        code, path = entry[:2], entry[3:]
        if code[0] in "RC":  # a rename or copy: the next entry is the source
            i += 1
        file = root / path
        digest = hashlib.sha256(file.read_bytes()).hexdigest() if file.is_file() else ""
        status[path] = (code, digest)
    return status


def changed_files(before: dict, after: dict) -> list[str]:
    """``git status`` lines the run added or altered, e.g. ``' M docs/screens/fine.svg'``."""
    lines = []
    for path in sorted(set(before) | set(after)):
        if before.get(path) == after.get(path):
            continue
        code = after[path][0] if path in after else "back to clean:"
        lines.append(f"{code} {path}")
    return lines


REAL_TIME = ("tests/acq/record/", "tests/acq/link/", "tests/acq/device/", "tests/polecal/deck/",
             "tests/acq/gx3/test_gx3_emulator.py", "tests/acq/mip/test_mip_emulator.py",
             "tests/acq/nortek/test_nortek_emulator.py", "tests/polecal/test_readme.py", "tests/polecal/test_demo.py")
"""Test files and folders (from the checkout's root) whose tests run devices in real time (module docstring)."""


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:
        path = Path(str(item.fspath)).resolve()
        if path.is_relative_to(ROOT) and path.relative_to(ROOT).as_posix().startswith(REAL_TIME):
            item.add_marker(pytest.mark.xdist_group("real-time"))


def pytest_sessionstart(session) -> None:
    session.stash[_STATUS_KEY] = git_status()


def pytest_sessionfinish(session, exitstatus) -> None:
    before = session.stash.get(_STATUS_KEY, None)
    if before is None:
        return
    after = git_status()
    if after is None:
        return
    lines = changed_files(before, after)
    if not lines:
        return
    reporter = session.config.pluginmanager.get_plugin("terminalreporter")
    message = (f"the test run changed `git status` of {ROOT}: tests must write only into tmp_path, so find "
               f"the test that writes these and point it at tmp_path (or, if you edited them during the run, "
               f"run again):\n  " + "\n  ".join(lines))
    if reporter is not None:
        reporter.write_sep("=", "git status changed by the tests", red=True, bold=True)
        reporter.write_line(message)
    else:
        print(message)
    if session.exitstatus == 0:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
