"""Where the test suite's own files are, for test modules at any depth of tests/."""

from pathlib import Path

TESTS_DIR = Path(__file__).resolve().parent
TEST_DATA = TESTS_DIR / "data"
REPO_ROOT = TESTS_DIR.parent
