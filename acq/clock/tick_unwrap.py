"""Unwrap a device's wrapping tick counter into seconds, reporting wraps, resets and gaps.

DESIGN.md §4. The GX3 timer is a u32 counting 62 500 ticks/s, so it wraps every
2³² / 62 500 = 68 719.48 s ≈ 19.09 h (reference/gx3.md §1.4); the PHINS Std Bin validity
time is time of day in 100 µs steps (reference/phins.md §2.3), i.e. a counter of modulus
864 000 000 at 10 000 ticks/s — ``TickUnwrapper(10_000, modulus=864_000_000)``.

A new value ``v`` after the previous one ``p`` is read as (``M`` = modulus,
``δ = (v − p) mod M``):

- ``v ≥ p``: forward by ``δ``; a forward step longer than ``gap_s`` is reported as a *gap*
  (dropout, or a timer set forward) but unwrapped normally.
- ``v < p`` and ``δ ≤ wrap_window_s``: the counter passed ``M`` — a *wrap*.
- ``v < p`` otherwise: the timer went back far from the wrap point (power cycle, soft reset,
  GX3 0xD7 "restart timer at value") — a *reset*. A new epoch begins: the output restarts
  at ``v / ticks_per_s`` (it goes backwards, which is what
  :class:`acq.clock.discipline.ClockDiscipline` needs to re-anchor), and the wrap count restarts.

A reset that happens just before the wrap point cannot be told from a wrap by the counter
alone; the clock discipline then sees it as an offset step.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike

from acq.errors import ProtocolError

__all__ = ["TickEvent", "TickUnwrapper"]


@dataclass(frozen=True)
class TickEvent:
    """Something the counter did: ``kind`` is ``"wrap"``, ``"reset"`` or ``"gap"``.

    ``index`` is the 0-based count of values given to the unwrapper at the first value after
    the event; ``ticks_before``/``ticks_after`` are the raw counter values either side.
    """

    kind: str
    index: int
    ticks_before: int
    ticks_after: int

    def to_dict(self) -> dict:
        return asdict(self)


class TickUnwrapper:
    """Online unwrapper of one device's counter (scalar :meth:`update`, array :meth:`update_many`).

    Parameters
    ----------
    ticks_per_s : counter rate (Hz); GX3 62 500.
    bits : counter width; the modulus is ``2**bits`` unless ``modulus`` is given.
    modulus : counter modulus (e.g. 864 000 000 for a 100 µs time of day).
    wrap_window_s : a decrease counts as a wrap only if the forward distance modulo the
        modulus is at most this (s); default 600 s.
    gap_s : forward steps longer than this (s) are reported as gaps; default 1 s.
    """

    def __init__(self, ticks_per_s: float = 62_500, bits: int = 32, *, modulus: int | None = None,
                 wrap_window_s: float = 600.0, gap_s: float = 1.0) -> None:
        if not ticks_per_s > 0:
            raise ValueError(f"TickUnwrapper: ticks_per_s must be > 0, got {ticks_per_s!r}")
        self.modulus = int(modulus) if modulus is not None else 1 << int(bits)
        if self.modulus < 2 or self.modulus > (1 << 62):
            raise ValueError(f"TickUnwrapper: modulus must be in [2, 2**62], got {self.modulus}")
        if not 0 < wrap_window_s * ticks_per_s < self.modulus:
            raise ValueError(f"TickUnwrapper: wrap_window_s={wrap_window_s!r} must be > 0 and shorter "
                             f"than the wrap period {self.modulus / ticks_per_s:.6g} s")
        if not gap_s > 0:
            raise ValueError(f"TickUnwrapper: gap_s must be > 0, got {gap_s!r}")
        self.ticks_per_s = float(ticks_per_s)
        self._wrap_window = int(wrap_window_s * ticks_per_s)
        self._gap = gap_s * ticks_per_s
        self.events: list[TickEvent] = []
        self.reset()

    def reset(self) -> None:
        """Forget the previous value (e.g. after a reconnect); keeps :attr:`events`."""
        self._prev: int | None = None
        self._base = 0          # wraps × modulus in the current epoch
        self._count = 0
        self.epoch = 0          # number of resets seen
        self.n_wraps = 0

    def _check(self, ticks: np.ndarray) -> np.ndarray:
        if ticks.ndim != 1:
            raise ValueError(f"TickUnwrapper: ticks must be 1-D, got shape {ticks.shape}")
        if ticks.dtype.kind == "f":
            if not np.all(np.isfinite(ticks)) or np.any(ticks != np.round(ticks)):
                bad = ticks[~np.isfinite(ticks) | (ticks != np.round(ticks))][0]
                raise ProtocolError(f"TickUnwrapper: tick value {float(bad)!r} is not an integer")
        elif ticks.dtype.kind not in "iu":
            raise ValueError(f"TickUnwrapper: ticks must be integers, got dtype {ticks.dtype}")
        t = ticks.astype(np.int64)
        out = (t < 0) | (t >= self.modulus)
        if np.any(out):
            raise ProtocolError(f"TickUnwrapper: tick value {int(t[out][0])} outside [0, {self.modulus})")
        return t

    def update(self, ticks: int) -> float:
        """Seconds of the current epoch for one raw counter value (same rules as :meth:`update_many`)."""
        if not isinstance(ticks, (int, np.integer)) or not 0 <= ticks < self.modulus:
            return float(self.update_many(np.array([ticks]))[0])  # the array path names the problem
        v = int(ticks)
        prev = v if self._prev is None else self._prev
        step = v - prev
        kinds = []
        if step < 0:
            if step + self.modulus <= self._wrap_window:
                kinds.append("wrap")
                self._base += self.modulus
                self.n_wraps += 1
                if step + self.modulus > self._gap:
                    kinds.append("gap")
            else:
                kinds.append("reset")
                self._base = 0
                self.epoch += 1
        elif step > self._gap:
            kinds.append("gap")
        self.events.extend(TickEvent(kind, self._count, prev, v) for kind in kinds)
        self._prev = v
        self._count += 1
        return (v + self._base) / self.ticks_per_s

    def update_many(self, ticks: ArrayLike) -> np.ndarray:
        """Seconds of the current epoch for raw counter values in arrival order.

        ticks : (N,) integers in [0, modulus). Returns (N,) float64 s. Events are appended to
        :attr:`events` with their index in the whole stream. A value outside [0, modulus) or
        not an integer (a corrupt field) raises :class:`~acq.errors.ProtocolError`; wrong
        shapes or types raise ``ValueError``.
        """
        v = self._check(np.asarray(ticks))
        n = len(v)
        if n == 0:
            return np.empty(0)
        prev = np.empty(n, np.int64)
        prev[1:] = v[:-1]
        prev[0] = v[0] if self._prev is None else self._prev
        step = v - prev
        back = step < 0
        wrap = back & (step + self.modulus <= self._wrap_window)
        reset = back & ~wrap
        gap = (step > self._gap) | (wrap & (step + self.modulus > self._gap))
        # Wraps counted since the last reset in this call (or since the call began).
        wraps = np.cumsum(wrap)
        last_reset = np.maximum.accumulate(np.where(reset, np.arange(n), -1))
        wraps_at_reset = np.where(last_reset >= 0, wraps[np.maximum(last_reset, 0)], 0)
        base = np.where(last_reset >= 0, 0, self._base) + (wraps - wraps_at_reset) * self.modulus
        out = (v + base) / self.ticks_per_s

        for i in np.flatnonzero(wrap | reset | gap):
            kind = "reset" if reset[i] else "wrap" if wrap[i] else "gap"
            self.events.append(TickEvent(kind, self._count + int(i), int(prev[i]), int(v[i])))
            if wrap[i] and gap[i]:
                self.events.append(TickEvent("gap", self._count + int(i), int(prev[i]), int(v[i])))
        self.n_wraps += int(wraps[-1])
        self.epoch += int(np.count_nonzero(reset))
        self._base = int(base[-1])
        self._prev = int(v[-1])
        self._count += n
        return out
