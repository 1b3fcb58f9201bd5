"""Make a starter configuration file for --config.

``polecal config init [PATH]`` writes PATH (default polecal.toml): the packaged defaults
(calib/default_config.toml, the AT26-17 vehicle) with every key commented out beside its
documentation, under live table headers. A key left commented keeps its default, so the file
holds only the keys a user uncomments and changes. An existing file is not overwritten unless
--force is given.
"""

from __future__ import annotations

import re
from pathlib import Path

HELP = "make a starter config file (every key commented out, with its documentation)"
DEFAULT_PATH = "polecal.toml"

_KEY_LINE = re.compile(r"^(\s*)([A-Za-z0-9_\-\"'.]+\s*=.*)$")


def add_arguments(parser) -> None:
    sub = parser.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    init = sub.add_parser("init", help="write a starter config file",
                          description="Write a starter config file: every key of the built-in defaults "
                          "commented out beside its documentation. Uncomment and change only the keys that "
                          "differ for your vehicle.")
    init.add_argument("path", metavar="PATH", nargs="?", default=DEFAULT_PATH,
                      help=f"the file to write (default: {DEFAULT_PATH})")
    init.add_argument("--force", action="store_true", help="replace PATH if it exists")


def run(args) -> int:
    from polecal import __version__

    path = Path(args.path)
    write_new_file(path, starter_text(__version__), force=args.force)
    print(f"wrote {path}: every key commented out at its built-in default; uncomment and change only those that "
          f"differ for your vehicle, then give --config {path}")
    return 0


def starter_text(version: str) -> str:
    """The default config with each key line (and its continuation lines) commented out."""
    from calib.config import default_config_path

    defaults = default_config_path().read_text(encoding="utf-8")
    header = (f"# Starter polecal configuration, made by `polecal config init` (polecal {version}).\n"
              "#\n"
              "# Every key below is commented out and shows its built-in default (an optional key, marked\n"
              "# so, shows an example: left out, it is unset). Uncomment and change\n"
              "# only the keys that differ for your vehicle: a key left out keeps its default, so this\n"
              "# file holds just what you changed. Any command given --config FILE names a wrong key.\n"
              "#\n")
    return header + "".join(_comment_out_keys(defaults.splitlines(keepends=True)))


def _comment_out_keys(lines: list[str]):
    depth = 0  # open brackets of a value that spans lines
    for line in lines:
        match = _KEY_LINE.match(line)
        if depth > 0 or (match and not line.lstrip().startswith("#")):
            indent = line[:len(line) - len(line.lstrip())]
            yield f"{indent}# {line.lstrip()}"
            depth += _bracket_balance(line.split("=", 1)[1] if depth == 0 else line)
        else:
            yield line


def _bracket_balance(value: str) -> int:
    """Opened minus closed brackets in a TOML value fragment, outside strings and comments."""
    balance, quote = 0, None
    for ch in value:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch == "#":
            break
        elif ch in "[{":
            balance += 1
        elif ch in "]}":
            balance -= 1
    return balance


def write_new_file(path: Path, text: str, *, force: bool) -> None:
    """Write ``text`` to ``path`` whole or not at all (:func:`acq.atomic_file.atomic_write_text`:
    temporary file, fsync, rename, fsync of the folder)."""
    from acq.atomic_file import atomic_write_text
    from calib.errors import ConfigError

    folder = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise ConfigError(f"{path}: is a directory; name the file to write, e.g. {path / DEFAULT_PATH}")
    if path.exists() and not force:
        raise ConfigError(f"{path}: exists, not overwritten (give --force to replace it)")
    if not folder.is_dir():
        raise ConfigError(f"{path}: folder {folder} does not exist")
    atomic_write_text(path, text)
