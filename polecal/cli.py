"""The ``polecal`` command: one entry point, one subcommand per job.

Each subcommand is a module in :mod:`polecal.commands` with ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``; this table names them. Command
modules import their heavy dependencies inside ``run`` so ``polecal --help`` stays quick.

Exit status: 0 success, 2 usage error (argparse), 1 failure with a one-line message
naming the problem, 130 on Ctrl-C. Every failure is that one line, ``polecal COMMAND: error: …``:
a :class:`~acq.errors.PolecalError` carries its own message (file, field, value); an operating
system error that no command anticipated is named by its file and reason; anything else is a
bug, reported in one line as such (``POLECAL_DEBUG=1`` shows the traceback).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from acq.errors import PolecalError
from polecal import __version__

COMMANDS: dict[str, str] = {
    "simulate": "polecal.commands.simulate",
    "log": "polecal.commands.log",
    "decode": "polecal.commands.decode",
    "mock": "polecal.commands.mock",
    "replay": "polecal.commands.replay",
    "demo": "polecal.commands.demo",
    "axis-check": "polecal.commands.axis_check",
    "align": "polecal.commands.align",
    "deck": "polecal.commands.deck",
    "allan": "polecal.commands.allan",
    "fuse": "polecal.commands.fuse",
    "recover": "polecal.commands.recover",
    "udev": "polecal.commands.udev",
    "config": "polecal.commands.config",
}


class _Parser(argparse.ArgumentParser):
    """argparse with a usage error in one line, like every other polecal error (exit status 2)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (`{self.prog} --help` shows the usage)\n")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; with ``only``, that command's options alone are built (the other
    commands stay valid choices) so that running one command imports only its module."""
    parser = _Parser(
        prog="polecal",
        description="Acquire, calibrate and fuse a pole-mounted MicroStrain GX3 against a PHINS INS "
        "to measure ocean currents with an ADV from a moving AUV.",
    )
    parser.add_argument("--version", action="version", version=f"polecal {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name in COMMANDS.items():
        if only is not None and name != only:
            sub.add_parser(name)
            continue
        module = importlib.import_module(module_name)
        cmd = sub.add_parser(name, help=module.HELP, description=module.__doc__)
        module.add_arguments(cmd)
        cmd.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run ``polecal`` with ``argv`` (default: ``sys.argv[1:]``); return the exit status."""
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(argv[0] if argv and argv[0] in COMMANDS else None)
    if not argv:
        parser.print_help(sys.stderr)
        return 2
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0)
    if args.command is None:
        parser.print_help(sys.stderr)
        return 2
    name = " ".join([args.command] + [v for k, v in vars(args).items() if k.endswith("_command") and v])
    try:
        return int(args._run(args) or 0)
    except PolecalError as exc:
        print(f"polecal {name}: error: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # e.g. `polecal decode … | head`
        sys.stderr.close()
        return 0
    except OSError as exc:
        if os.environ.get("POLECAL_DEBUG"):
            raise
        print(f"polecal {name}: error: {_os_error_text(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"polecal {name}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: still one line for the user, the traceback on request
        if os.environ.get("POLECAL_DEBUG"):
            raise
        print(f"polecal {name}: internal error: {type(exc).__name__}: {exc} "
              "(a bug in polecal; POLECAL_DEBUG=1 shows where)", file=sys.stderr)
        return 1


def _os_error_text(exc: OSError) -> str:
    """``FILE: reason`` of an operating-system error (both files for a rename or link)."""
    reason = exc.strerror or str(exc)
    if exc.filename is None:
        return reason
    if exc.filename2 is not None:
        return f"{exc.filename} -> {exc.filename2}: {reason}"
    return f"{exc.filename}: {reason}"


def entry_point() -> None:  # pragma: no cover - thin wrapper for console_scripts
    sys.exit(main())
