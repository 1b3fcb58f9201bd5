"""Sample-by-sample fusion for the live pipeline: the same model, the exact Kalman filter.

:class:`LiveFilter` runs the textbook filter (predict, Joseph update) on every GX3 sample
with the covariance propagated, linearised at its own previous estimate — the model,
quadrature, innovation monitor, α/β adaptation and divergence recovery are those of the
offline engine (:mod:`fusion.filters.engine`), which is its fast equivalent once the
covariance has converged. No smoothing (it would need the future).
"""

from __future__ import annotations

import numpy as np

from fusion.discretize import van_loan
from fusion.filters.engine import EngineOptions, Level
from fusion.filters.kalman import predict, update
from fusion.filters.model import InputQuadrature
from fusion.filters.monitor import InnovationMonitor
from fusion.filters.result import RECORD_KEYS, FusionEvent, compute_outputs
from fusion.inputs import FIELDS, FusionInputs

__all__ = ["LiveFilter"]


class LiveFilter:
    """One filter fed one sample at a time (module docstring); ``model`` from :func:`fusion.filters.build_model`."""

    def __init__(self, model, options: EngineOptions | None = None):
        self.model = model
        self.options = options = options or EngineOptions()
        lin = self.lin = model.linear
        self.disc = lin.discrete()
        self.quad = InputQuadrature(self.disc.G, self.disc.dt, lin.input_rows)
        self.monitor = InnovationMonitor(options.monitor, len(lin.monitor), lin.dt)
        self.period = max(1, int(round(options.monitor.adapt_period_s / lin.dt)))
        self._levels: dict[tuple[int, ...], Level] = {}
        self.x: np.ndarray | None = None
        self.P: np.ndarray | None = None
        self.count = 0
        self.converged = False
        self.events: list[FusionEvent] = []
        self.last: dict[str, np.ndarray] = {}
        self.nis = float("nan")

    @property
    def level(self) -> Level:
        """Steady-state reference of the current noise level (its Q and R; the convergence test)."""
        mon = self.monitor
        key = (mon.ia, mon.ib, mon.ij)
        if key not in self._levels:
            self._levels[key] = Level(self.disc, mon.alpha, mon.beta, self.lin.monitor, mon.jitter_level)
        return self._levels[key]

    def step(self, sample) -> dict[str, list[float]]:
        """Filter one GX3 sample — a mapping (or object with attributes) of the :data:`fusion.inputs.FIELDS`
        for one time (``t_s`` a number, the others vectors) — and return its record (exactly
        :data:`fusion.filters.result.RECORD_KEYS`, lists of 3 floats). Everything else of the
        sample's output (sigmas, tilt, NIS, α) is in :attr:`last`."""
        get = sample.get if hasattr(sample, "get") else lambda name: getattr(sample, name)
        chunk = FusionInputs(**{name: np.asarray(get(name), dtype=float).reshape((1,) if w == 1 else (1, w))
                                for name, w in FIELDS.items()})
        lin, disc, mon = self.lin, self.disc, self.monitor
        u, level_in, y = self.model.inputs(chunk, None if self.x is None else self.x[None])
        b, h, irregular = self.quad(chunk.t_s, u, level_in)
        lev = self.level
        if self.x is None:
            x_pred, P_pred = np.zeros(lin.n), lin.P0.copy()
            self.events.append(FusionEvent(float(chunk.t_s[0]), "start", f"{lin.name} live filter started"))
        else:
            Phi, Q = disc.Phi, lev.Q
            if irregular[0]:
                Phi, Qd = van_loan(lin.F, np.eye(lin.n), lin.Qc, float(h[0]))
                Q = lev.alpha * Qd
                self.events.append(FusionEvent(float(chunk.t_s[0]), "gap", f"step of {h[0]:.4f} s propagated exactly"))
            x_pred, P_pred = predict(self.x, self.P, Phi, Q, b[0])
        upd = update(x_pred, P_pred, y[0], disc.H, lev.R)
        self.x, self.P = upd.x, upd.P
        M = lin.monitor
        obs = mon.observe((M @ upd.nu)[None], np.linalg.inv(M @ upd.S @ M.T)[None], use=self.converged)
        self.nis = float(obs.nis[0])
        mon.observe_jitter(self.quad.jitter)
        t = float(chunk.t_s[0])
        if obs.alarm is not None:
            self.P = lin.P0.copy()
            self.converged = False
            mon.diverged()
            self.events.append(FusionEvent(t, "divergence", f"innovation test T = {obs.T[0]:.0f}; "
                                                            "covariance re-initialised"))
        elif not self.converged and (self.count + 1) % self.options.converge_check == 0 and \
                lev.excess_harm(self.P - lev.ss.P_post, lin.slices["dv"]) < self.options.converge_tol:
            self.converged = True
            self.events.append(FusionEvent(t, "converged",
                                           f"covariance near its steady state (alpha = {lev.alpha:.3g})"))
        self.count += 1
        if self.count % self.period == 0 and mon.end_period():
            self.events.append(FusionEvent(t, "adapt", f"alpha = {mon.alpha:.3g}, beta = {mon.beta:.3g}, "
                                                       f"jitter = {np.sqrt(mon.jitter_level) * 1e3:.2g} mm/s"))
        sl = lin.slices
        cols = compute_outputs(self.model, chunk, self.x[None], self.P[sl["dv"], sl["dv"]] + np.diag(mon.jitter_var),
                               np.diag(self.P)[sl["bg"]], np.diag(self.P)[sl["ba"]])
        cols.update(nis=np.array([self.nis]), alpha=np.array([mon.alpha]), beta=np.array([mon.beta]))
        self.last = {key: value[0] for key, value in cols.items()}
        return {key: self.last[key].tolist() for key in RECORD_KEYS}
