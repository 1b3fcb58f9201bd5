"""The layering of DESIGN.md §2 and issue 18, checked by import-linter against pyproject's contracts.

acq <- calib <- fusion <- polecal; inside acq the protocol packages and the serial link sit below
the device streams, the logs and the recorder; inside fusion the offline and live pipelines sit
above the product, the filters and the model. Each package's ``__init__`` docstring says what it
may import; ``lint-imports`` checks every import statement of the tree (lazy ones included)
against the contracts, and the contracts are checked to name every part of acq and fusion, so a
new package cannot slip past the layering.
"""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

from tests.paths import REPO_ROOT

ROOT = REPO_ROOT
TESTS = ROOT / "tests"
CONTRACTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]


def _children(package: str) -> set[str]:
    """The direct sub-packages and modules of a top-level package of the checkout."""
    folder = ROOT / package
    names = {p.stem for p in folder.glob("*.py") if p.name != "__init__.py"}
    names |= {p.name for p in folder.iterdir() if (p / "__init__.py").is_file()}
    return names


def _layered(container: str) -> set[str]:
    """Every name in the layers of the contract whose container is ``container``."""
    (contract,) = [c for c in CONTRACTS if c["type"] == "layers" and c.get("containers") == [container]]
    return {name.strip() for layer in contract["layers"] for name in re.split(r"[|:]", layer)}


def test_the_imports_keep_every_contract():
    lint = Path(sys.executable).with_name("lint-imports")
    run = subprocess.run([str(lint), "--no-cache", "--config", str(ROOT / "pyproject.toml")], cwd=ROOT,
                         capture_output=True, text=True, timeout=240)
    assert run.returncode == 0, run.stdout + run.stderr
    assert f"Contracts: {len(CONTRACTS)} kept, 0 broken." in run.stdout, run.stdout


def test_the_acq_layers_name_every_part_of_acq():
    assert _children("acq") == _layered("acq")


def test_the_fusion_layers_name_every_part_of_fusion_but_the_simulator():
    (sim,) = [c for c in CONTRACTS if c.get("source_modules") == ["fusion.sim"]]
    others = {f"fusion.{name}" for name in _children("fusion") - {"sim", "errors", "rowwise"}}
    assert _children("fusion") - {"sim"} == _layered("fusion")
    assert set(sim["forbidden_modules"]) == others


def test_every_package_says_its_job():
    for init in sorted(p for top in ("acq", "calib", "fusion", "polecal") for p in (ROOT / top).rglob("__init__.py")):
        text = init.read_text()
        assert text.startswith('"""') and len(text.split('"""')[1].strip()) > 20, f"{init}: no docstring"


def test_the_readme_architecture_names_every_package():
    text = (ROOT / "README.md").read_text().split("## Architecture", 1)[1]
    tree = text.split("```text", 1)[1].split("```", 1)[0]
    for top in ("acq", "fusion"):
        for name in sorted(_children(top)):
            entry = f"{name}/" if (ROOT / top / name).is_dir() else f"{name}.py"
            assert entry in tree, f"README architecture: {top}/{entry} missing"


def test_the_tests_mirror_the_packages():
    """Every folder of tests/ is a package of the tree (tests/acq/gx3 tests acq/gx3), and the
    suite keeps no test module at its top: each one sits with the package it tests."""
    folders = [p.parent for p in TESTS.rglob("__init__.py") if p.parent != TESTS]
    assert folders
    for folder in folders:
        package = ROOT / folder.relative_to(TESTS)
        assert (package / "__init__.py").is_file(), f"{folder.relative_to(ROOT)} mirrors no package"
    assert sorted(p.name for p in TESTS.glob("test_*.py")) == []
