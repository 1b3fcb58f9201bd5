"""Run every benchmark (``python -m bench``) or those named (``python -m bench gx3 nmea``); each
writes its section of bench/RESULTS.md (``--no-write``: print only). polecal's packages are
byte-compiled first, as an installation's are (:func:`bench.common.byte_compile_sources`)."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import time

import bench
from bench.common import byte_compile_sources, command_line, report, unpack, write_section


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    parser.add_argument("names", nargs="*", help="benchmark names (bench_<name>.py); default all")
    parser.add_argument("--quick", action="store_true", help="smaller inputs, for a smoke run")
    parser.add_argument("--no-write", action="store_true", help="print the results, leave bench/RESULTS.md alone")
    args = parser.parse_args()
    names = args.names or sorted(m.name[6:] for m in pkgutil.iter_modules(bench.__path__)
                                 if m.name.startswith("bench_"))
    byte_compile_sources()
    for name in names:
        module = importlib.import_module(f"bench.bench_{name}")
        print(f"== {name}", flush=True)
        started = time.time()
        results, tables = unpack(module.run(quick=args.quick))
        report(results)
        if not args.no_write:
            write_section(name, module, results, command_line(), started, tables=tables)


if __name__ == "__main__":
    main()
