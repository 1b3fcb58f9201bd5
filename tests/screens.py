"""Where the deck tests save their screenshots (SVG).

By default a folder inside the test's ``tmp_path``, so the suite never rewrites the tracked ``docs/screens/``.
``python -m tests.screens`` regenerates the documentation's screens: it runs the deck tests with
``POLECAL_SCREENS_DIR`` set to ``docs/screens``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ENV = "POLECAL_SCREENS_DIR"
DOCS_SCREENS = Path(__file__).resolve().parents[1] / "docs" / "screens"
DECK_TESTS = tuple(f"tests/polecal/deck/test_deck_{name}.py" for name in ("app", "fine", "fusion"))


def screens_dir(tmp_path: Path) -> Path:
    """The folder to save screenshots into: ``$POLECAL_SCREENS_DIR`` if set, else ``tmp_path/screens``."""
    chosen = os.environ.get(ENV)
    path = Path(chosen) if chosen else tmp_path / "screens"
    path.mkdir(parents=True, exist_ok=True)
    return path


def main() -> int:
    """Run the deck tests writing their screens into docs/screens (exit code of pytest)."""
    root = DOCS_SCREENS.parents[1]
    env = dict(os.environ, **{ENV: str(DOCS_SCREENS)})
    return subprocess.call([sys.executable, "-m", "pytest", "-q", *DECK_TESTS], cwd=root, env=env)


if __name__ == "__main__":
    sys.exit(main())
