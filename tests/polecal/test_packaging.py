"""What `pip install .` gives a user: every data file of the packages, imported from site-packages.

1. A wheel built from the packages as they are on disk holds every git-tracked non-Python file
   inside a shipped package (the deck's style sheet, the default config, the udev template, …):
   `polecal deck` once crashed on every installed run because its ``deck.tcss`` was left out.
2. Under CI (``CI=true``) the suite runs against the installed package, not the checkout: the
   packages — in this process and in a child started from the checkout as the tests start
   ``python -m polecal`` — come from site-packages. ``bench`` and ``fuzz`` are no part of the
   package: the tests import them from the checkout.
"""

from __future__ import annotations

import fnmatch
import importlib
import os
import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest

from tests.paths import REPO_ROOT

ROOT = REPO_ROOT
PACKAGES = ("acq", "calib", "fusion", "polecal", "udev")
"""The top-level packages the wheel ships (pyproject's packages.find)."""


def _find_patterns() -> tuple[list[str], list[str]]:
    find = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]["find"]
    return find["include"], find.get("exclude", [])


def shipped_package(directory: Path) -> str | None:
    """The dotted name of the package ``directory`` (relative to the root) is, if the wheel ships it."""
    name = ".".join(directory.parts)
    include, exclude = _find_patterns()
    if not name or not any(fnmatch.fnmatchcase(name, p) for p in include):
        return None
    if any(fnmatch.fnmatchcase(name, p) for p in exclude):
        return None
    return name


def tracked_files() -> list[Path]:
    """Files git tracks in the checkout (relative paths); the test needs a git checkout."""
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("needs a git checkout to know the tracked files")
    out = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True, check=True).stdout
    return [Path(p) for p in out.decode().split("\0") if p]


def package_data_files() -> list[str]:
    """Tracked non-.py files inside a shipped package, as wheel paths."""
    files = []
    for path in tracked_files():
        if path.suffix == ".py" or not (ROOT / path.parent / "__init__.py").is_file():
            continue
        if shipped_package(path.parent) is not None:
            files.append(path.as_posix())
    return sorted(files)


@pytest.fixture(scope="module")
def wheel_names(tmp_path_factory) -> set[str]:
    """Names in a wheel built (offline, no build isolation) from a copy of the packages on disk,
    so no build/ or *.egg-info is left in the checkout."""
    source = tmp_path_factory.mktemp("source")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, source / name)
    for package in PACKAGES:
        shutil.copytree(ROOT / package, source / package)  # __pycache__ too, as `pip install .` sees it
    dist = tmp_path_factory.mktemp("dist")
    result = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index",
                             "-q", "-w", str(dist), str(source)], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, f"pip wheel failed:\n{result.stdout}\n{result.stderr}"
    (wheel,) = dist.glob("polecal-*.whl")
    with zipfile.ZipFile(wheel) as zf:
        return set(zf.namelist())


def test_the_package_data_list_finds_the_known_files():
    files = package_data_files()
    for known in ("polecal/deck/deck.tcss", "calib/default_config.toml", "udev/99-polecal.rules.template"):
        assert known in files
    assert not any(f.startswith(("bench/", "tests/", "fuzz/", "docs/")) for f in files)


def test_every_tracked_package_data_file_is_in_the_wheel(wheel_names):
    missing = [f for f in package_data_files() if f not in wheel_names]
    assert not missing, f"tracked package files missing from the wheel (pyproject package-data): {missing}"


def test_the_wheel_ships_the_packages_and_no_bytecode_or_checkout_extras(wheel_names):
    tops = {name.split("/")[0] for name in wheel_names if not name.split("/")[0].endswith(".dist-info")}
    assert tops == set(PACKAGES)
    assert "polecal/cli.py" in wheel_names and "acq/record/logger.py" in wheel_names
    assert not [n for n in wheel_names if "__pycache__" in n or n.endswith((".pyc", ".pyo"))]


def _installed_locations(cwd: Path) -> dict[str, str]:
    """Where a child Python started in ``cwd`` imports each package from."""
    code = "import importlib, sys; [print(importlib.import_module(n).__file__) for n in sys.argv[1:]]"
    out = subprocess.run([sys.executable, "-c", code, *PACKAGES], cwd=cwd, capture_output=True, text=True,
                         check=True, timeout=60).stdout.split()
    return dict(zip(PACKAGES, out, strict=True))


def _site_packages() -> list[Path]:
    paths = sysconfig.get_paths()
    return sorted({Path(paths[k]).resolve() for k in ("purelib", "platlib")})


def _from_site_packages(file: str) -> bool:
    where = Path(file).resolve()
    return any(where.is_relative_to(site) for site in _site_packages())


@pytest.mark.skipif(os.environ.get("CI") != "true", reason="under CI only (CI=true): a developer's tree runs "
                    "the checkout through PYTHONPATH (README, developers)")
def test_under_ci_the_suite_imports_the_installed_package():
    here = {name: importlib.import_module(name).__file__ for name in PACKAGES}
    shadowed = {name: f for name, f in here.items() if not _from_site_packages(f)}
    assert not shadowed, f"imported from the checkout, not site-packages {_site_packages()}: {shadowed}"
    child = _installed_locations(ROOT)  # `python -m polecal` from the checkout puts its cwd first on sys.path
    shadowed = {name: f for name, f in child.items() if not _from_site_packages(f)}
    assert not shadowed, f"a child Python in {ROOT} imports from the checkout (PYTHONSAFEPATH unset?): {shadowed}"
    for name in ("bench", "fuzz"):  # not packaged: from the checkout, on top of the installed packages
        module = importlib.import_module(name)
        assert Path(module.__file__).resolve().is_relative_to(ROOT / name)
