"""Smooth scalar time profiles with analytic first and second derivatives.

The truth trajectory (DESIGN.md §6) is built from these: every profile maps times
``t : (N,) s`` to ``(value, d/dt value, d²/dt² value)``, three (N,) arrays, so rates and
accelerations are exact rather than differenced. Angles built from :class:`Steps`,
:class:`Sines`, :func:`product` and :func:`total` are C3; a :class:`Steps` with
``derivative=1`` (a smooth *bump*, e.g. a velocity whose integral is a smooth step) is C2.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

__all__ = ["Constant", "Profile", "Sines", "Steps", "product", "smoothsteps", "total"]

Triple = tuple[np.ndarray, np.ndarray, np.ndarray]


def smoothsteps(x: np.ndarray, orders: tuple[int, ...]) -> list[np.ndarray]:
    """Derivatives of orders ``orders`` (each 0–3) of the septic smooth step at ``x`` (clipped to [0, 1]).

    S(x) = x⁴(35 − 84x + 70x² − 20x³) rises from 0 at x ≤ 0 to 1 at x ≥ 1; S′, S″ and S‴
    vanish at both ends, so a step built from it is C3. Peak slope S′(½) = 35/16.
    """
    x = np.clip(x, 0.0, 1.0)
    xy = x * (1.0 - x)
    out = []
    for order in orders:
        if order == 0:
            out.append(x**4 * (35.0 - 84.0 * x + 70.0 * x * x - 20.0 * x**3))
        elif order == 1:
            out.append(140.0 * xy**3)
        elif order == 2:
            out.append(420.0 * xy * xy * (1.0 - 2.0 * x))
        elif order == 3:
            out.append(840.0 * xy * (1.0 - 5.0 * xy))
        else:
            raise ValueError(f"smooth-step derivative order must be 0..3, got {order}")
    return out


PEAK_SLOPE = 35.0 / 16.0
"""Peak of S′: a step of size δ over T seconds peaks at rate δ·35/(16 T)."""


class Profile:
    """A scalar function of time with exact first and second derivatives."""

    def __call__(self, t: np.ndarray) -> Triple:  # pragma: no cover - interface
        raise NotImplementedError


class Constant(Profile):
    """The constant ``value``."""

    def __init__(self, value: float = 0.0):
        self.value = float(value)

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        zero = np.zeros_like(t)
        return zero + self.value, zero, zero.copy()


class Steps(Profile):
    """``initial`` plus non-overlapping smooth steps; step k rises by ``deltas[k]`` over
    ``[starts[k], starts[k] + durations[k]]``.

    ``derivative=1`` gives the time derivative of that step sequence instead (a bump of
    area ``deltas[k]`` per step, ``initial`` ignored): a velocity whose displacement is a
    smooth step.
    """

    def __init__(self, initial: float, starts: Sequence[float], durations: Sequence[float],
                 deltas: Sequence[float], derivative: int = 0):
        self.initial = float(initial)
        self.starts = np.asarray(starts, dtype=float)
        self.durations = np.asarray(durations, dtype=float)
        self.deltas = np.asarray(deltas, dtype=float)
        self.derivative = int(derivative)
        if self.derivative not in (0, 1):
            raise ValueError(f"Steps: derivative must be 0 or 1, got {derivative}")
        if not (self.starts.shape == self.durations.shape == self.deltas.shape):
            raise ValueError("Steps: starts, durations and deltas must have the same length")
        if np.any(self.durations <= 0.0):
            raise ValueError("Steps: durations must be > 0")
        ends = self.starts + self.durations
        if np.any(self.starts[1:] < ends[:-1] - 1e-12):
            raise ValueError("Steps: steps must be sorted and must not overlap")
        self.levels = self.initial + np.concatenate([[0.0], np.cumsum(self.deltas)])

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        if self.starts.size == 0:
            return Constant(0.0 if self.derivative else self.initial)(t)
        k = np.searchsorted(self.starts, t, side="right") - 1
        n = self.derivative
        done = (k >= 0) & (t >= self.starts[k] + self.durations[k])  # past step k: flat
        value = self.levels[np.where(k < 0, 0, k + done)] if n == 0 else np.zeros_like(t)
        d1, d2 = np.zeros_like(t), np.zeros_like(t)
        moving = np.flatnonzero((k >= 0) & ~done)
        if moving.size:  # only samples inside a step need the polynomial
            km = k[moving]
            dur, delta = self.durations[km], self.deltas[km]
            s0, s1, s2 = smoothsteps((t[moving] - self.starts[km]) / dur, (n, n + 1, n + 2))
            value[moving] = self.levels[km] + delta * s0 if n == 0 else delta * s0 / dur**n
            d1[moving] = delta * s1 / dur ** (n + 1)
            d2[moving] = delta * s2 / dur ** (n + 2)
        return value, d1, d2


class Sines(Profile):
    """Σ_k ``amplitudes[k]``·sin(2π ``freqs_hz[k]`` t + ``phases_rad[k]``)."""

    def __init__(self, amplitudes: Sequence[float], freqs_hz: Sequence[float], phases_rad: Sequence[float]):
        self.amplitudes = np.asarray(amplitudes, dtype=float)
        self.omegas = 2.0 * np.pi * np.asarray(freqs_hz, dtype=float)
        self.phases = np.asarray(phases_rad, dtype=float)
        if not (self.amplitudes.shape == self.omegas.shape == self.phases.shape):
            raise ValueError("Sines: amplitudes, freqs_hz and phases_rad must have the same length")

    def __call__(self, t):
        t = np.asarray(t, dtype=float)
        value, d1, d2 = np.zeros_like(t), np.zeros_like(t), np.zeros_like(t)
        for a, w, ph in zip(self.amplitudes, self.omegas, self.phases, strict=True):
            s, c = np.sin(w * t + ph), np.cos(w * t + ph)
            value += a * s
            d1 += a * w * c
            d2 -= a * w * w * s
        return value, d1, d2


class _Combined(Profile):
    def __init__(self, parts: Sequence[Profile], rule: Callable[[list[Triple]], Triple]):
        self.parts, self.rule = list(parts), rule

    def __call__(self, t):
        return self.rule([p(t) for p in self.parts])


def _sum_rule(triples: list[Triple]) -> Triple:
    return tuple(sum(parts[i] for parts in triples) for i in range(3))  # type: ignore[return-value]


def _product_rule(triples: list[Triple]) -> Triple:
    (a, a1, a2), (b, b1, b2) = triples
    return a * b, a1 * b + a * b1, a2 * b + 2.0 * a1 * b1 + a * b2


def total(*profiles: Profile) -> Profile:
    """Sum of ``profiles``."""
    return _Combined(profiles, _sum_rule)


def product(a: Profile, b: Profile) -> Profile:
    """Product ``a·b`` (e.g. oscillations ``a`` faded in and out by a window ``b``)."""
    return _Combined([a, b], _product_rule)
