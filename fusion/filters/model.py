"""What a fusion model gives the filter engine: frozen linear matrices and per-sample inputs.

Both models (:mod:`~fusion.filters.seed`, :mod:`~fusion.filters.full`) are written as

    ẋ = F x + u(t) + w,   w ~ intensity Q_c          (continuous, F constant)
    y_k = H x_k + v_k,     v_k ~ N(0, R)              (per GX3 sample)

with ``u`` and ``y`` computed from the sample data and, for the nonlinear terms of the full
model, a linearisation point ``x_lin`` (an earlier estimate of the same samples): every
nonlinear function ``f(x)`` enters as ``f(x_lin) + F (x − x_lin)``, so ``u = f(x_lin) − F x_lin``
(DESIGN.md §5.5; the frozen ``F`` and ``H`` are the Jacobians at zero flex and zero vehicle
rate, the time-varying remainder rides in ``u``/``y``). Discretisation: ``Φ``, ``Q_d`` by Van
Loan over the nominal step; the input over step ``k−1 → k`` is ``b_k = Γ/Δt · Δt_k ū_k`` with
``ū_k`` the third-order Adams–Moulton average ``(5u_k + 8u_{k−1} − u_{k−2})/12`` (trapezoid
after a start or an irregular step), plus any ``level`` differences the model adds directly
(the report's differenced velocity input, eq. 3.18).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fusion.errors import FusionError
from fusion.model.discretize import input_integral, van_loan

__all__ = ["DiscreteModel", "InputQuadrature", "LinearModel", "across"]


def across(axis: np.ndarray, m: int) -> np.ndarray:
    """(2, m) projection of the first three measurement rows onto two unit vectors ⟂ ``axis`` (3,)."""
    a = axis / np.linalg.norm(axis)
    helper = np.eye(3)[int(np.argmin(np.abs(a)))]
    u1 = np.cross(a, helper)
    u1 /= np.linalg.norm(u1)
    out = np.zeros((2, m))
    out[0, :3], out[1, :3] = u1, np.cross(a, u1)
    return out


@dataclass
class LinearModel:
    """Frozen matrices of a model (module docstring).

    name : model name. F : (n, n) 1/s. Qc : (n, n) process intensity (before α). H : (m, n).
    R : (m, m) per-sample measurement covariance at ``dt`` (before β). P0 : (n, n) initial covariance.
    dt : nominal GX3 step, s. monitor : (k, m) projection of the measurement onto what the
    innovation monitor watches — the gyro motion delta across the pole (the along-pole component
    and the pseudo-measurements are left out). slices : state name → slice. input_rows : the
    leading states that have inputs (``u`` is zero below them). measured_rows : the leading
    measurement rows that can be non-zero (the pseudo-measurements below them are always 0).
    """

    name: str
    F: np.ndarray
    Qc: np.ndarray
    H: np.ndarray
    R: np.ndarray
    P0: np.ndarray
    dt: float
    monitor: np.ndarray
    slices: dict[str, slice]
    input_rows: int
    measured_rows: int

    def __post_init__(self):
        n, m = self.F.shape[0], self.H.shape[0]
        for name, M, shape in (("F", self.F, (n, n)), ("Qc", self.Qc, (n, n)), ("H", self.H, (m, n)),
                               ("R", self.R, (m, m)), ("P0", self.P0, (n, n))):
            if M.shape != shape or not np.all(np.isfinite(M)):
                raise FusionError(f"model {self.name}: matrix {name} must be finite with shape {shape}, "
                                  f"got {M.shape}")
        if self.monitor.ndim != 2 or self.monitor.shape[1] != m:
            raise FusionError(f"model {self.name}: monitor projection must have {m} columns, got {self.monitor.shape}")
        if not self.dt > 0.0:
            raise FusionError(f"model {self.name}: nominal step must be positive, got {self.dt!r}")

    @property
    def n(self) -> int:
        """State dimension."""
        return self.F.shape[0]

    @property
    def m(self) -> int:
        """Measurement dimension."""
        return self.H.shape[0]

    def discrete(self, dt: float | None = None) -> DiscreteModel:
        """Φ, Q_d (unit α) and Γ/Δt over ``dt`` (default: the nominal step), and R at that step."""
        dt = self.dt if dt is None else float(dt)
        Phi, Qd = van_loan(self.F, np.eye(self.n), self.Qc, dt)
        G = input_integral(self.F, dt) / dt
        # White sensor noise: σ² = N²/Δt (report eq. 3.29) — R scales as 1/Δt, the pseudo-rows alike.
        return DiscreteModel(dt, Phi, Qd, G, self.H, self.R * (self.dt / dt))


@dataclass(frozen=True)
class DiscreteModel:
    """One step of a model: ``dt`` s, ``Phi`` (n, n), ``Qd`` (n, n) at α = 1, ``G = Γ/Δt`` (n, n),
    ``H`` (m, n), ``R`` (m, m) at β = 1."""

    dt: float
    Phi: np.ndarray
    Qd: np.ndarray
    G: np.ndarray
    H: np.ndarray
    R: np.ndarray


class InputQuadrature:
    """Turns input rates ``u`` (N, n) into step increments ``b`` (N, n), carrying across chunks.

    ``b[k]`` is the input over the step ending at sample ``k`` (zero for the very first sample).
    A step is regular when its length is within ``tolerance`` (relative) of the nominal ``dt``;
    ``irregular[k]`` flags the others (gaps, clock steps), which the filter propagates exactly,
    and the rule falls back to the trapezoid next to them.

    Unresolved motion: the Adams–Moulton step error is about ``ε_k = Δt (Δ³u)_k / 24`` (third
    difference of the rate); motion faster than the samples resolve (instantaneous samples of a
    broadband flex alias) makes consecutive step errors the differences ``j_k − j_{k−1}`` of a
    jitter ``j`` of the velocity *at* the samples, which the integral cannot follow:
    ``var j ≈ ½ var ε``. With the truth simulator the third-difference estimate is steadily
    ``1/√2`` of the actual step error (0.02–0.5° flex at 1–5 Hz), so ``var j ≈ mean(ε̂²)``:
    :attr:`jitter` holds ``ε̂²`` (N, 3) of the first three inputs (NaN where it is undefined).
    """

    def __init__(self, G: np.ndarray, dt: float, rows: int | None = None, tolerance: float = 0.25):
        self.rows = G.shape[0] if rows is None else rows
        self.G, self.dt, self.tolerance = G[:, :self.rows], dt, tolerance
        self.count = 0
        self.t_prev = 0.0
        self.u_hist = np.empty((0, self.rows))
        self.regular_hist = np.zeros(0, dtype=bool)
        self.level_prev: np.ndarray | None = None
        self.jitter = np.empty((0, 3))

    def __call__(self, t: np.ndarray, u: np.ndarray, level: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Increments ``b`` (N, n), step lengths ``h`` (N,) s (0 for the first sample) and ``irregular`` (N,)."""
        n, first = len(t), self.count == 0
        u = u[:, :self.rows]
        h = np.diff(np.concatenate([[t[0] if first else self.t_prev], t]))
        regular = np.abs(h - self.dt) <= self.tolerance * self.dt
        regular[0] |= first
        hist = self.u_hist
        pad = np.repeat((hist if len(hist) else u)[:1], 3 - len(hist), axis=0)
        ext = np.concatenate([pad, hist, u])                   # ext[3 + k] = u_k
        u1, u2, u3 = ext[2:2 + n], ext[1:1 + n], ext[:n]
        reg = np.concatenate([np.zeros(3 - len(self.regular_hist), dtype=bool), self.regular_hist, regular])
        r1, r2 = reg[2:2 + n], reg[1:1 + n]
        index = self.count + np.arange(n)
        am3 = regular & r1 & (index >= 2)
        avg = (5.0 * u + 8.0 * u1 - u2) * (1.0 / 12.0)
        trap = np.flatnonzero(~am3)
        avg[trap] = 0.5 * (u[trap] + u1[trap])
        b = (h[:, None] * avg) @ self.G.T
        eps = (h[:, None] / 24.0) * (u[:, :3] - 3.0 * u1[:, :3] + 3.0 * u2[:, :3] - u3[:, :3])
        eps[~(am3 & r2 & (index >= 3))] = np.nan
        self.jitter = eps * eps
        if level is not None:
            level = level[:, :self.rows]
            previous = level[:1] if first else self.level_prev[None]
            b[:, :self.rows] += level - np.concatenate([previous, level[:-1]])
            self.level_prev = level[-1].copy()
        if first:
            b[0] = 0.0
        self.count += n
        self.t_prev = float(t[-1])
        self.u_hist = ext[-3:].copy()
        self.regular_hist = reg[-3:].copy()
        return b, h, ~regular
