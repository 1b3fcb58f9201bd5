"""Rows of float columns as compact JSON objects, one ``bytes`` per row, at 9 significant digits.

The fused log's per-sample topics are hundreds of thousands of messages an hour (issue 17), and
formatting their numbers was the largest part of writing them: ``%.9g`` costs about 0.2 µs a
number in CPython, 5–8 µs a ``/fusion/motion`` row. Here the numbers are rounded to 9 significant
digits in numpy (:func:`nine_digits`), written at once by orjson (its shortest round-trip form of
each rounded double — the same 9 digits, ``0.0000284222413`` or ``8.14218052e-6`` where ``%.9g``
writes ``2.84222413e-05`` and ``8.14218052e-06``), and put behind their keys by one ``%s``
template, a few hundred rows at a time: about half the time, the same values as ``%.9g``.
"""

from __future__ import annotations

import json

import numpy as np
import orjson

__all__ = ["json_rows", "nine_digits"]

BLOCK_NUMBERS = 32_768
"""Numbers formatted per pass (a few hundred kB of temporaries, which stay in cache and are reused:
over a whole window of rows at once, fresh pages for each temporary cost a third more)."""


_EXACT_POWER = 22
"""10**k is a double exactly for |k| ≤ 22: scaling by it is one correctly rounded operation."""
_TIE_MARGIN = 1e-6
"""A scaled value this close to a half integer may round the other way than its exact decimal does
(the scaled value is within 2.2e-7 of exact below 1e9): such numbers go through ``%.9g``."""


def nine_digits(x: np.ndarray) -> np.ndarray:
    """``x`` (any shape, finite floats) rounded to 9 significant digits: each element is the double
    ``float('%.9g' % v)`` gives (C's correctly rounded conversion), computed in numpy — the value is
    scaled by an exact power of ten to 9 digits before the point, rounded to an integer, and scaled
    back, each step correctly rounded; the rare element whose scaled value lies within
    :data:`_TIE_MARGIN` of a tie, or whose power of ten is not exact (|x| < 1e-14 or ≥ 1e31), takes
    ``%.9g`` itself."""
    x = np.asarray(x, dtype=float)
    a = np.abs(x)
    exponent = np.floor(np.log10(np.where(a > 0.0, a, 1.0)))
    k = 8.0 - exponent
    exact = np.abs(k) <= _EXACT_POWER
    power = 10.0 ** np.where(exact, np.abs(k), 0.0)
    up = k >= 0.0
    scaled = np.where(up, x * power, x / power)
    whole = np.round(scaled)
    out = np.where(up, whole / power, whole * power)
    odd = ~exact | (np.abs(np.abs(scaled - np.trunc(scaled)) - 0.5) < _TIE_MARGIN)
    if odd.any():
        out[odd] = [float(b"%.9g" % v) for v in x[odd].tolist()]
    return out


def json_rows(names: tuple[str, ...], columns: list[np.ndarray]) -> list[bytes]:
    """Compact JSON objects ``{name: value, …}``, one per row of ``columns`` ((N,) or (N, k) floats:
    a number or a list of k numbers per name), numbers at 9 significant digits (module docstring).

    9 significant digits give back every float32 exactly (the GX3 sends float32) and a float64 to
    5·10⁻¹⁰ relative — a million times finer than the uncertainties the fusion reports with its
    values (``sigma_*``), and the precision of the motion CSV. A value that is not a number (NaN,
    ±inf; a vector with such a component) is left out of its row: its key is missing
    (:mod:`acq.log.schemas`).
    """
    parts, blocks = [], []
    for name, column in zip(names, columns, strict=True):
        column = np.asarray(column, dtype=float)
        width = 1 if column.ndim == 1 else column.shape[1]
        key = json.dumps(name).replace("%", "%%").encode()
        parts.append((key + b":" + (b"%s" if column.ndim == 1 else b"[" + b",".join([b"%s"] * width) + b"]"), width))
        blocks.append(column.reshape(len(column), width))
    template = b"{" + b",".join(p for p, _ in parts) + b"}"
    if not blocks:
        return []
    block = np.concatenate(blocks, axis=1)
    n, width = block.shape
    if width == 0:
        return [template] * n
    rows: list[bytes] = []
    step = max(1, BLOCK_NUMBERS // width)
    for start in range(0, n, step):
        rows += _rows(template, parts, block[start:start + step])
    return rows


def _rows(template: bytes, parts: list[tuple[bytes, int]], block: np.ndarray) -> list[bytes]:
    """:func:`json_rows` of the rows of ``block`` (N, width)."""
    n, width = block.shape
    finite = np.isfinite(block)
    text = orjson.dumps(nine_digits(np.where(finite, block, 0.0)).ravel(), option=orjson.OPT_SERIALIZE_NUMPY)
    numbers = text[1:-1].split(b",")
    rows = (b"\n".join([template] * n) % tuple(numbers)).split(b"\n")
    for i in np.flatnonzero(~finite.all(axis=1)).tolist():
        kept, start = [], 0
        for part, count in parts:
            if finite[i, start:start + count].all():
                kept.append(part % tuple(numbers[i * width + start:i * width + start + count]))
            start += count
        rows[i] = b"{" + b",".join(kept) + b"}"
    return rows
