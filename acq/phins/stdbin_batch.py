"""Vectorised decoding of a whole raw Std Bin capture into numpy structured arrays.

:func:`decode_capture` finds exactly the frames :class:`acq.phins.stdbin_framer.StdbinFramer` finds
when fed the same bytes (same resynchronisation rule, same statistics), then decodes each run
of frames that share a layout in one go: the frames are viewed as a structured big-endian
dtype built from :mod:`acq.phins.stdbin_table`, and the table's conversions are applied to whole
columns. Values are bit-identical to the framer's messages:

* ``fields[name]`` equals ``message.fields[name]`` (vectors as ``(N, k)``, beacon ids and
  other raw bytes as ``(N, k)`` uint8);
* ``raw[name]`` equals ``message.raw[name]`` (float32 fields stay float32);
* ``flags[name]`` (``ins_user_flags`` …) equals ``message.fields[name]`` (object arrays of tuples);
* a frame without a block has NaN in its float fields, −1 in its integer fields, zeros in its
  byte fields and None in its flags (:meth:`StdbinCapture.has` tells which frames carry a block).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from acq.message import FramerStats
from acq.phins.status import algo_flags, system_flags, user_flags
from acq.phins.stdbin_codec import MESSAGE_TYPE, days_from_civil
from acq.phins.stdbin_table import (
    BLOCKS,
    BLOCKS_BY_NAME,
    GROUPS,
    HEADER_SI,
    HEADERS,
    MASK_TABLES,
    TICKS_PER_S,
    Layout,
    Si,
    layout,
)

__all__ = ["StdbinCapture", "decode_capture", "find_frames"]

_INVALID, _INCOMPLETE, _BAD, _GOOD = 0, 1, 2, 3
_FLAG_FUNCTIONS = {"algo_flags": algo_flags, "system_flags": system_flags, "user_flags": user_flags}
_MASK_FIELDS = ("navigation_bitmask", "extended_navigation_bitmask", "external_data_bitmask")
_MASK_SI = {"nav": "nav_mask", "ext": "ext_nav_mask", "external": "external_mask"}


@dataclass(frozen=True)
class StdbinCapture:
    """Every frame of a capture. ``fields``, ``raw`` : structured (N,); ``offset``, ``length`` : (N,).

    ``flags``: the flag-name fields (``ins_user_flags`` …), object arrays (N,) of tuples, kept
    out of ``fields`` so that it stays a plain numeric array. ``stats`` and ``buffered`` are
    what a :class:`~acq.phins.stdbin_framer.StdbinFramer` fed the whole capture reports
    (``buffered``: trailing bytes of a possible unfinished frame).
    """

    fields: np.ndarray
    raw: np.ndarray
    flags: dict[str, np.ndarray]
    offset: np.ndarray
    length: np.ndarray
    stats: FramerStats
    buffered: int

    def __len__(self) -> int:
        return len(self.offset)

    def has(self, block: str) -> np.ndarray:
        """(N,) bool: which frames carry the named block."""
        b = BLOCKS_BY_NAME[block]
        name = _MASK_SI[b.group]
        if name not in (self.fields.dtype.names or ()):
            return np.zeros(len(self), dtype=bool)
        mask = self.fields[name]
        return (mask >= 0) & (((mask >> b.bit) & 1) == 1)

    def columns(self) -> dict[str, np.ndarray]:
        """Plain arrays by field name (``offset_B`` and every polecal field), for tables and files."""
        out = {"offset_B": self.offset}
        out.update((name, self.fields[name]) for name in self.fields.dtype.names)
        out.update(self.flags)
        return out


def _as_uint8(data) -> np.ndarray:
    if isinstance(data, np.ndarray) and data.dtype == np.uint8 and data.ndim == 1:
        return data
    if isinstance(data, (bytes, bytearray, memoryview)):
        return np.frombuffer(data, np.uint8)
    return np.frombuffer(bytes(data), np.uint8)


def _mask_sizes(group: str, masks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    sizes, unknown = MASK_TABLES[group]
    total = np.zeros(masks.shape, dtype=np.int64)
    bad = np.zeros(masks.shape, dtype=bool)
    for k in range(4):
        byte = (masks >> (8 * k)) & 0xFF
        total += sizes[k][byte]
        bad |= unknown[k][byte]
    return total, bad


def _candidates(d: np.ndarray):
    """Every ``IX`` position with its status, masks key and implied size (vectorised)."""
    n = len(d)
    cand = np.flatnonzero((d[:-1] == 0x49) & (d[1:] == 0x58)).astype(np.int64)
    status = np.full(len(cand), _INVALID, dtype=np.int8)
    keys = np.zeros((len(cand), 4), dtype=np.int64)
    size = np.zeros(len(cand), dtype=np.int64)
    has3 = cand + 3 <= n
    status[~has3] = _INCOMPLETE
    version = np.zeros(len(cand), dtype=np.int64)
    version[has3] = d[cand[has3] + 2]
    for v, header in HEADERS.items():
        sel = np.flatnonzero(has3 & (version == v))
        complete = cand[sel] + header.size <= n
        status[sel[~complete]] = _INCOMPLETE
        sel = sel[complete]
        if not len(sel):
            continue
        dtype = np.dtype({"names": [f.name for f in header.fields if f.name != "magic"],
                          "formats": [">" + {1: "u1", 2: "u2", 4: "u4"}[f.size] for f in header.fields
                                      if f.name != "magic"],
                          "offsets": [header.offset(f.name) for f in header.fields if f.name != "magic"],
                          "itemsize": header.size})
        head = np.ascontiguousarray(sliding_window_view(d, header.size)[cand[sel]]).view(dtype)[:, 0]
        implied = np.full(len(sel), header.size + 4, dtype=np.int64)
        unknown = np.zeros(len(sel), dtype=bool)
        keys[sel, 0] = v
        for col, (group, name) in enumerate(zip(GROUPS, _MASK_FIELDS, strict=True), start=1):
            if name not in dtype.names:
                continue
            masks = head[name].astype(np.int64)
            keys[sel, col] = masks
            total, bad = _mask_sizes(group, masks)
            implied += total
            unknown |= bad
        ok = ~unknown & (implied == head["telegram_size"])
        size[sel] = implied
        sel = sel[ok]
        complete = cand[sel] + size[sel] <= n
        status[sel[~complete]] = _INCOMPLETE
        status[sel[complete]] = _BAD
    for length in np.unique(size[status == _BAD]):
        sel = np.flatnonzero((status == _BAD) & (size == length))
        rows = sliding_window_view(d, int(length))[cand[sel]]
        total = rows[:, :-4].sum(axis=1, dtype=np.uint64) & np.uint64(0xFFFFFFFF)
        received = rows[:, -4:].astype(np.uint64) @ np.array([1 << 24, 1 << 16, 1 << 8, 1], dtype=np.uint64)
        status[sel[total == received]] = _GOOD
    return cand, status, keys, size


def find_frames(data) -> tuple[np.ndarray, np.ndarray, np.ndarray, FramerStats, int]:
    """Frames of a capture as the streaming framer finds them.

    Returns ``offset`` (N,), ``length`` (N,), ``keys`` (N, 4) (version, nav, ext, external
    masks), the :class:`FramerStats` and the number of trailing buffered bytes.
    """
    d = _as_uint8(data)
    n = len(d)
    cand, status, keys, size = _candidates(d)
    live = np.flatnonzero(status != _INVALID)
    good = live[status[live] == _GOOD]
    starts, ends = cand[good], cand[good] + size[good]
    if np.all(starts[1:] >= ends[:-1]):
        accepted = good
    else:  # a checksum-valid candidate inside another one: resolve in stream order
        accepted, pos = [], 0
        for i in good:
            if cand[i] >= pos:
                accepted.append(i)
                pos = cand[i] + size[i]
        accepted = np.asarray(accepted, dtype=np.int64)
    starts, ends = cand[accepted], cand[accepted] + size[accepted]
    others = live[status[live] != _GOOD]
    inside = _inside(cand[others], starts, ends)
    gap = others[~inside]
    waiting = gap[status[gap] == _INCOMPLETE]
    stop = int(cand[waiting[0]]) if len(waiting) else n
    keep = starts < stop
    accepted, starts, ends = accepted[keep], starts[keep], ends[keep]
    bad = int(np.count_nonzero((status[gap] == _BAD) & (cand[gap] < stop)))
    if stop < n:
        buffered = n - stop
    else:
        last = int(ends[-1]) if len(ends) else 0
        buffered = int(n > last and d[n - 1] == 0x49)
    stats = FramerStats(bytes_in=n, bad_checksums=bad)
    stats.skipped_bytes = n - buffered - int(np.sum(size[accepted]))
    if len(accepted):
        stats.frames[MESSAGE_TYPE] = len(accepted)
    return starts, size[accepted], keys[accepted], stats, buffered


def _inside(points: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Whether each point lies inside one of the sorted, disjoint spans [start, end)."""
    if not len(starts):
        return np.zeros(len(points), dtype=bool)
    i = np.searchsorted(starts, points, side="right") - 1
    return (i >= 0) & (points < ends[np.maximum(i, 0)])


# ---------------------------------------------------------------------------------------
# columns


def _si_kind(s: Si, first) -> tuple[str, int]:
    """Output kind (float, int, bytes, object) and width of one conversion; ``first``: its first source."""
    if s.kind in _FLAG_FUNCTIONS:
        return "object", 0
    if s.kind != "linear":
        return "float", 0
    if first.kind == "bytes":
        return "bytes", first.size
    if first.kind == "int" and s.factors[0] is None:
        return "int", 0
    return "float", s.width


def _scale(column: np.ndarray, factor: float | None, kind: str) -> np.ndarray:
    if kind == "int":
        return column.astype(np.int64)
    x = column.astype(np.float64)
    if factor is None or factor == 1.0:
        return x
    return -x if factor == -1.0 else x * factor


def _si_column(s: Si, cols: list[np.ndarray], kind: str) -> np.ndarray:
    """numpy twin of :func:`acq.phins.stdbin_codec._si_expression` (same operations, same order)."""
    if s.kind == "linear":
        if kind == "bytes":
            return cols[0]
        terms = [_scale(c, f, kind) for c, f in zip(cols, s.factors, strict=True)]
        return terms[0] if len(terms) == 1 else np.stack(terms, axis=-1)
    if s.kind == "ticks":
        return cols[0].astype(np.int64) / TICKS_PER_S
    if s.kind == "lon":
        x = cols[0].astype(np.float64)
        return np.where(x > 180.0, x - 360.0, x)
    if s.kind == "depth":
        return np.where(cols[0] == 0, -cols[1].astype(np.float64), np.nan)
    if s.kind in _FLAG_FUNCTIONS:
        key = cols[0].astype(np.uint64) << np.uint64(32)
        if len(cols) > 1:
            key |= cols[1].astype(np.uint64)
        uniq, inverse = np.unique(key, return_inverse=True)
        flags = np.empty(len(uniq), dtype=object)
        for i, k in enumerate(uniq.tolist()):
            flags[i] = _FLAG_FUNCTIONS[s.kind](*((k >> 32, k & 0xFFFFFFFF) if len(cols) > 1 else (k >> 32,)))
        return flags[inverse.reshape(-1)]
    if s.kind == "utc":
        year, month, day, ticks = (c.astype(np.int64) for c in cols)
        month_days = days_from_civil(year + month // 12, month % 12 + 1, 1) - days_from_civil(year, month, 1)
        valid = (month >= 1) & (month <= 12) & (day >= 1) & (day <= month_days)
        return np.where(valid, days_from_civil(year, month, day) * 86400 + ticks / TICKS_PER_S, np.nan)
    raise AssertionError(f"unknown conversion kind {s.kind!r}")


_ABSENT = {"float": np.nan, "int": -1, "bytes": 0}


def _dtype(kind: str, width: int, code: str = "") -> tuple:
    base = {"float": np.float32 if code == "F4" else np.float64, "int": np.int64, "bytes": np.uint8}[kind]
    return (base, (width,)) if width else (base,)


def _order(layouts: list[Layout]) -> tuple[list[str], list[str]]:
    """Union of SI and raw names over ``layouts``, in table order."""
    present = {b.name for lay in layouts for b in lay.blocks}
    versions = {lay.version for lay in layouts}
    head = {f.name for v in versions for f in HEADERS[v].fields}
    si = [s.name for s in HEADER_SI if s.sources[0] in head]
    raw = ["header.magic"] + [f"header.{f.name}" for f in HEADERS[max(versions, default=5)].fields
                              if f.name != "magic" and f.name in head]
    for group in GROUPS:
        for b in BLOCKS[group]:
            if b.name in present:
                si += [s.name for s in b.si]
                raw += [f"{b.name}.{f.name}" for f in b.fields]
    return si, raw + ["checksum"]


def _layout_groups(keys: np.ndarray) -> tuple[list[Layout], np.ndarray]:
    """Distinct layouts of the frames and each frame's index into them (via runs of equal keys)."""
    if not len(keys):
        return [], np.zeros(0, dtype=np.int64)
    starts = np.flatnonzero(np.concatenate([[True], np.any(keys[1:] != keys[:-1], axis=1)]))
    index: dict[tuple[int, ...], int] = {}
    run_group = [index.setdefault(tuple(k), len(index)) for k in keys[starts].tolist()]
    group_of = np.repeat(np.asarray(run_group, dtype=np.int64), np.diff(np.append(starts, len(keys))))
    return [layout(*k) for k in index], group_of


def _specs(layouts: list[Layout]) -> tuple[dict, dict, set, set]:
    """Output column specs: SI and raw name → (kind, width, code); names present in every layout."""
    si, raw = {}, {"header.magic": ("bytes", 2, "B2"), "checksum": ("int", 0, "U4")}
    si_all, raw_all = None, None
    for lay in layouts:
        fields = {name: f for name, f, _ in lay.raw_fields}
        for name, f in fields.items():
            raw.setdefault(name, (f.kind, f.size if f.kind == "bytes" else 0, f.code))
        for s, sources in lay.si:
            si.setdefault(s.name, (*_si_kind(s, fields[sources[0]]), ""))
        names = {s.name for s, _ in lay.si}
        si_all = names if si_all is None else si_all & names
        raw_all = set(fields) if raw_all is None else raw_all & set(fields)
    return si, raw, si_all or set(), (raw_all or set()) | {"header.magic", "checksum"}


def _allocate(specs: dict, order: list[str], everywhere: set, n: int) -> tuple[np.ndarray, dict]:
    numeric = [name for name in order if name in specs and specs[name][0] != "object"]
    out = np.empty(n, dtype=[(name, *_dtype(*specs[name])) for name in numeric])
    for name in numeric:
        if name not in everywhere:
            out[name] = _ABSENT[specs[name][0]]
    flags = {name: np.full(n, None, dtype=object) for name in order
             if name in specs and specs[name][0] == "object"}
    return out, flags


def _frame_rows(d: np.ndarray, offsets: np.ndarray, size: int) -> np.ndarray:
    """(N, size) uint8 bytes of the frames at ``offsets`` (a view when they are back to back)."""
    if len(offsets) and np.all(np.diff(offsets) == size):
        return d[offsets[0]:offsets[0] + size * len(offsets)].reshape(-1, size)
    return sliding_window_view(d, size)[offsets]


def decode_capture(data) -> StdbinCapture:
    """Decode every Std Bin frame of a raw capture (bytes-like) into structured arrays."""
    d = _as_uint8(data)
    offset, length, keys, stats, buffered = find_frames(d)
    n = len(offset)
    layouts, group_of = _layout_groups(keys)
    si_specs, raw_specs, si_all, raw_all = _specs(layouts)
    si_order, raw_order = _order(layouts)
    fields, flags = _allocate(si_specs, si_order, si_all, n)
    raw_out, _ = _allocate(raw_specs, raw_order, raw_all, n)
    for g, lay in enumerate(layouts):
        idx = slice(None) if len(layouts) == 1 else np.flatnonzero(group_of == g)
        rows = _frame_rows(d, offset[idx], lay.size)
        frames = np.ascontiguousarray(rows).view(lay.numpy_dtype())[:, 0]
        raw = {name: frames[name] for name, _, _ in lay.raw_fields}
        raw["header.magic"] = rows[:, :2]
        raw["checksum"] = frames["checksum"]
        for name, column in raw.items():
            raw_out[name][idx] = column
        for s, sources in lay.si:
            kind = si_specs[s.name][0]
            target = flags[s.name] if kind == "object" else fields[s.name]
            target[idx] = _si_column(s, [raw[q] for q in sources], kind)
    return StdbinCapture(fields, raw_out, flags, offset, length, stats, buffered)
