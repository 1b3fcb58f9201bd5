"""Group PHINS NMEA sentences into one navigation epoch per output burst.

Burst rule (applied to navigation sentences, :data:`EPOCH_TYPES`, in stream order):

1. ``HEHDT`` — the first sentence of the "PHINS standard" burst (phins.md §1.2) — starts a new epoch;
2. a sentence type already in the open epoch starts a new epoch (a burst whose HEHDT was lost,
   or a configuration without HEHDT);
3. ``PIXSE,HT_STS`` — the last sentence of the standard burst — closes the epoch at once, so an
   epoch is complete without waiting for the next burst; the next sentence opens a new one;
4. :meth:`EpochAssembler.flush` closes the open epoch at the end of a stream.

``PIXSE,TIME__`` gives the epoch its time, ``time_utc_s`` (seconds of day); a second TIME__ in an
open epoch is a new burst by rule 2. An epoch without TIME__ has no ``time_utc_s`` (batch: NaN);
stamp it with the host receive time instead. All types and both rules are arguments
(``start_types``, ``end_types``) for other output configurations.

Sensor-input echoes (``DEPIN_``, ``LOGDVL``, ``LOGWAT``, ``LOGIN_``, ``LMNIN_``), unknown and
malformed sentences take no part. An epoch is ``Message(protocol="nmea", type="epoch")`` whose
fields are the union of its sentences' SI fields (``roll_rad``, ``pitch_rad``, ``heading_rad``,
``vel_ned_mps``, ``lat_deg``, ``lon_deg``, ``altitude_m``, ``depth_m``, ``time_utc_s`` from TIME__,
``heading_std_rad``…, ``pos_std_m``, ``vel_std_ned_mps``, ``surge_m``/``sway_m``/``heave_m``,
``algo_status``/``algo_flags``, ``system_*``, ``ht_*``, ``user_*``, ``rates_b_radps`` from HSATIT, …)
plus ``sentences`` (the types, in stream order). Where two sentences give the same field the one
earlier in :data:`EPOCH_TYPES` wins (HEHDT heading over HSATIT's, ATITUD roll over PHTRO's).
``raw`` maps each sentence type to its raw values.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence

import numpy as np

from acq.message import Message
from acq.phins.nmea_table import STANDARD_BURST

__all__ = ["EPOCH_TYPES", "BurstSplitter", "EpochAssembler", "epoch_columns", "epoch_fields", "epoch_message"]

#: Navigation sentence types that form epochs, in field-precedence order.
EPOCH_TYPES = STANDARD_BURST + (
    "PIXSE,HSATIT", "HETHS", "PHTRO", "PHLIN", "PHSPD", "PHINF", "INDYN", "PHOCT", "PHCMP",
)
_RANK = {t: i for i, t in enumerate(EPOCH_TYPES)}


class BurstSplitter:
    """The burst rule over sentence types: :meth:`step` says where epochs close."""

    def __init__(self, start_types: Iterable[str] = ("HEHDT",), end_types: Iterable[str] = ("PIXSE,HT_STS",)):
        self.start_types = frozenset(start_types)
        self.end_types = frozenset(end_types)
        self._open: set[str] = set()

    def step(self, type: str) -> tuple[bool, bool]:
        """For the next sentence of ``type``: (close the open epoch before it, close it after it)."""
        return self.split((type,))[0]

    def split(self, types: Iterable[str]) -> list[tuple[bool, bool]]:
        """:meth:`step` for each of ``types`` in turn (one loop, for whole captures)."""
        out, current, start, end = [], self._open, self.start_types, self.end_types
        for type in types:
            before = bool(current) and (type in start or type in current)
            if before:
                current = set()
            current.add(type)
            after = type in end
            if after:
                current = set()
            out.append((before, after))
        self._open = current
        return out


def epoch_message(messages: Sequence[Message]) -> Message:
    """The epoch of one burst's navigation ``messages`` (merge rule: module docstring)."""
    fields: dict = {}
    for m in sorted(messages, key=lambda m: _RANK[m.type]):
        for k, v in m.fields.items():
            fields.setdefault(k, v)
    fields["sentences"] = tuple(m.type for m in messages)
    return Message("nmea", "epoch", fields, {m.type: dict(m.raw) for m in messages})


def epoch_fields(messages: Sequence[Message], keys: Iterable[str]) -> dict:
    """The fields ``keys`` of :func:`epoch_message` of ``messages`` (those the burst has), without making
    the epoch: for a reader of a few fields, the merge alone (every field and raw value copied per
    epoch cost 20 times more)."""
    out: dict = {}
    for m in sorted(messages, key=lambda m: _RANK[m.type]):
        fields = m.fields
        for k in keys:
            if k not in out and k in fields:
                out[k] = fields[k]
    return out


class EpochAssembler:
    """Push decoded NMEA messages one by one; get epoch messages as bursts complete — or, with
    ``merge``, what it makes of each burst's messages (e.g. ``functools.partial(epoch_fields, keys=…)``)."""

    def __init__(self, start_types: Iterable[str] = ("HEHDT",), end_types: Iterable[str] = ("PIXSE,HT_STS",),
                 merge: Callable[[Sequence[Message]], object] = epoch_message):
        self._splitter = BurstSplitter(start_types, end_types)
        self._members: list[Message] = []
        self._merge = merge

    def push(self, message: Message) -> list[Message]:
        """Epochs completed by ``message`` (zero, one, or two when it both ends one and is an end type)."""
        if message.protocol != "nmea" or message.type not in _RANK:
            return []
        before, after = self._splitter.step(message.type)
        out = [self._close()] if before else []
        self._members.append(message)
        if after:
            out.append(self._close())
        return out

    def flush(self) -> list[Message]:
        """Close the open epoch, if any (end of stream)."""
        return [self._close()] if self._members else []

    def _close(self):
        members, self._members = self._members, []
        return self._merge(members)


def epoch_columns(columns: Mapping[str, Mapping[str, np.ndarray]], start_types: Iterable[str] = ("HEHDT",),
                  end_types: Iterable[str] = ("PIXSE,HT_STS",)) -> dict[str, np.ndarray]:
    """Epoch columns of a batch decode (same rule and values as :class:`EpochAssembler`).

    ``columns``: per-type columns with stream ``offset`` (as :func:`acq.phins.nmea_framer.decode_capture`);
    types outside :data:`EPOCH_TYPES` are ignored. Returns ``offset`` (of the epoch's first
    sentence), ``sentences`` (object array of type tuples), ``has.<type>`` (bool) and every numeric
    SI field: NaN (float), 0 (integer) or "" (text) where absent.
    """
    present = [t for t in EPOCH_TYPES if t in columns]
    offsets = np.concatenate([columns[t]["offset"] for t in present] + [np.zeros(0, dtype=np.int64)])
    ranks = np.concatenate([np.full(len(columns[t]["offset"]), _RANK[t], dtype=np.intp) for t in present]
                           + [np.zeros(0, dtype=np.intp)])
    order = np.argsort(offsets, kind="stable")
    offsets, ranks = offsets[order], ranks[order]
    starts = _epoch_starts(ranks, start_types, end_types)
    first = np.flatnonzero(starts)
    count = len(first)
    epoch_of = np.cumsum(starts) - 1
    out: dict[str, np.ndarray] = {"offset": offsets[first].astype(np.int64)}
    bounds = [*first.tolist(), len(ranks)]
    type_names = [EPOCH_TYPES[r] for r in ranks.tolist()]
    out["sentences"] = np.empty(count, dtype=object)
    out["sentences"][:] = [tuple(type_names[a:b]) for a, b in zip(bounds, bounds[1:], strict=False)]
    filled: dict[str, np.ndarray] = {}
    for rank in np.unique(ranks).tolist():
        type = EPOCH_TYPES[rank]
        ids = epoch_of[ranks == rank]
        has = np.zeros(count, dtype=bool)
        has[ids] = True
        out[f"has.{type}"] = has
        for name, col in columns[type].items():
            if name == "offset" or name.startswith("raw."):
                continue
            if name not in out:
                dtype = object if col.dtype.kind in "US" else col.dtype
                out[name] = np.full((count, *col.shape[1:]), _missing(col.dtype), dtype=dtype)
                filled[name] = np.zeros(count, dtype=bool)
            take = ~filled[name][ids]
            out[name][ids[take]] = col[take]
            filled[name][ids[take]] = True
    return out


def _epoch_starts(ranks: np.ndarray, start_types: Iterable[str], end_types: Iterable[str]) -> np.ndarray:
    """Whether each sentence (by :data:`EPOCH_TYPES` rank) opens an epoch, per the burst rule.

    Rules 1 and 3 are evaluated at once; if no type then repeats inside an epoch, rule 2 never
    fires and that is the answer; otherwise :class:`BurstSplitter` runs sentence by sentence.
    """
    n = len(ranks)
    is_start = np.isin(ranks, [_RANK[t] for t in start_types if t in _RANK])
    is_end = np.isin(ranks, [_RANK[t] for t in end_types if t in _RANK])
    starts = is_start.copy()
    starts[1:] |= is_end[:-1]
    starts[:1] = True
    keys = (np.cumsum(starts) - 1) * len(EPOCH_TYPES) + ranks
    if n == 0 or len(np.unique(keys)) == n:
        return starts
    starts, is_open = [], False
    for before, after in BurstSplitter(start_types, end_types).split(EPOCH_TYPES[r] for r in ranks.tolist()):
        starts.append(before or not is_open)
        is_open = not after
    return np.array(starts, dtype=bool)


def _missing(dtype: np.dtype):
    if dtype.kind == "f":
        return np.nan
    if dtype.kind in "US":
        return ""
    return 0
