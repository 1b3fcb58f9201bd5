"""Rewrite a cut or damaged MCAP log into a valid one.

A logger killed mid-dive (SIGKILL, power loss, full disk) leaves a log without summary or
footer, which indexed readers refuse. This walks the log's records in order and writes every
schema, channel and message of each complete record (times, sequence numbers and bytes
unchanged) into a new, valid file, stopping at the first record it cannot decode: with
polecal's logger that is everything up to its last flush (at most one second lost). A log
that is already valid is copied and reported as such. The report lists the messages kept per
topic and the bytes dropped.
"""

from __future__ import annotations

import argparse

HELP = "rewrite a truncated MCAP log (killed logger, power loss) into a valid one"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="LOG", help="the MCAP log to recover")
    parser.add_argument("-o", "--output", metavar="OUT",
                        help="file to write (default: LOG with .recovered.mcap, e.g. dive.recovered.mcap)")
    parser.add_argument("--force", action="store_true", help="overwrite OUT if it exists")


def run(args: argparse.Namespace) -> int:
    from acq.log.recover import default_output, recover
    from polecal.outputs import check_output

    output = args.output or default_output(args.log)
    check_output(output, "-o" if args.output else "output")
    report = recover(args.log, output, overwrite=args.force)
    for line in report.lines():
        print(line)
    return 0
