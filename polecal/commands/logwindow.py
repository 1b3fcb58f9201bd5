"""Shared options of the offline commands that read a log: the log itself and a time window."""

from __future__ import annotations

import argparse
import math


def window(text: str) -> tuple[float, float]:
    """argparse type: ``T0:T1`` seconds from the start of the log (either side may be empty)."""
    start, sep, end = text.partition(":")
    try:
        t0 = float(start) if start else 0.0
        t1 = float(end) if end else math.inf
    except ValueError:
        raise argparse.ArgumentTypeError(f"window must be T0:T1 in seconds, got {text!r}") from None
    if not sep:
        raise argparse.ArgumentTypeError(f"window must be T0:T1 in seconds (a colon between them), got {text!r}")
    if math.isnan(t0) or math.isnan(t1) or t1 <= t0:
        raise argparse.ArgumentTypeError(f"window must be T0:T1 with T1 > T0, got {text!r}")
    if t0 < 0.0 or math.isinf(t0):
        raise argparse.ArgumentTypeError(f"window T0 must be a finite number of seconds ≥ 0 (from the start of "
                                         f"the log), got {text!r}")
    return t0, t1


def add_log_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("log", metavar="LOG", help="a polecal MCAP log (its raw channels are enough)")
    parser.add_argument("--window", type=window, metavar="T0:T1",
                        help="use only this span, in seconds from the start of the log")


def log_start(arrays) -> float:
    """Earliest sample time of the log (s), the origin of --window."""
    return min(s.t_s[0] for s in _streams(arrays))


def _streams(arrays) -> list:
    streams = [s for s in (arrays.gx3, arrays.phins) if s is not None and len(s.t_s)]
    if not streams:
        from acq.errors import LogFileError

        raise LogFileError(f"{arrays.path}: no GX3 or PHINS samples (no /gx3/raw or /phins/raw data to decode)")
    return streams


def log_end(arrays) -> float:
    """Latest sample time of the log (s)."""
    return max(s.t_s[-1] for s in _streams(arrays))


def absolute(arrays, span: tuple[float, float] | None) -> tuple[float, float] | None:
    """A --window span in the log's own time (s since the Unix epoch); a :class:`LogFileError`
    when it starts after the log's last sample."""
    if span is None:
        return None
    t0 = log_start(arrays)
    length = log_end(arrays) - t0
    if span[0] >= length:
        from acq.errors import LogFileError

        raise LogFileError(f"--window {span[0]:g}:{span[1]:g} starts after the end of {arrays.path}, which holds "
                           f"{length:.1f} s of samples (the window is in seconds from its first sample)")
    return t0 + span[0], t0 + min(span[1], 1e12)
