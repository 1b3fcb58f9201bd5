"""Coverage-guided fuzzing of every framer with atheris (run on demand, not in CI).

    pip install atheris
    python fuzz/fuzz_framers.py -atheris_runs=2000000        # all framers
    python fuzz/fuzz_framers.py gx3 -max_total_time=600        # one framer for ten minutes

For each input the harness splits the bytes into chunks at fuzzer-chosen points, feeds them
to the framer and checks the two framer contracts: no exception escapes, and every input
byte is inside a returned frame, counted as skipped, or still buffered.
"""

from __future__ import annotations

import sys

FRAMERS = {
    "gx3": ("acq.gx3.framer", "Gx3Framer"),
    "mip": ("acq.mip.framer", "MipFramer"),
    "nmea": ("acq.phins.nmea_framer", "NmeaFramer"),
    "stdbin": ("acq.phins.stdbin_framer", "StdbinFramer"),
    "phins": ("acq.phins.port_framer", "PhinsPortFramer"),
    "nortek": ("acq.nortek.framer", "NortekFramer"),
}


def check_one(cls, data: bytes, cuts: list[int]) -> None:
    """Feed ``data`` cut at ``cuts``; assert the accounting invariant after every chunk."""
    framer = cls()
    framed = 0
    start = 0
    for end in [*sorted(c % (len(data) + 1) for c in cuts), len(data)]:
        framed += sum(len(f.raw) for f in framer.feed(data[start:end]))
        start = max(start, end)
        stats = framer.stats
        assert stats.bytes_in == start, (stats.bytes_in, start)
        if not hasattr(framer, "_framers"):  # a single framer: exact accounting
            assert framed + stats.skipped_bytes + framer.buffered == stats.bytes_in


def main() -> None:
    import importlib

    import atheris

    names = [a for a in sys.argv[1:] if not a.startswith("-")] or list(FRAMERS)
    classes = [getattr(importlib.import_module(m), c) for m, c in (FRAMERS[n] for n in names)]
    argv = [sys.argv[0]] + [a for a in sys.argv[1:] if a.startswith("-")]

    def test_one_input(buf: bytes) -> None:
        fdp = atheris.FuzzedDataProvider(buf)
        cuts = [fdp.ConsumeIntInRange(0, 1 << 16) for _ in range(fdp.ConsumeIntInRange(0, 8))]
        data = fdp.ConsumeBytes(fdp.remaining_bytes())
        for cls in classes:
            check_one(cls, data, cuts)

    atheris.instrument_all()
    atheris.Setup(argv, test_one_input)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
