"""Sample-by-sample fusion for the live pipeline: the same model, the exact Kalman filter.

:class:`LiveFilter` runs the textbook filter (predict, Joseph update) on every GX3 sample
with the covariance propagated, linearised at its own previous estimate — the model,
quadrature, innovation monitor, α/β adaptation and divergence recovery (covariance and state
re-initialised) are those of the offline engine (:mod:`fusion.filters.engine`), which is its fast equivalent once the
covariance has converged. No smoothing (it would need the future).

Per-sample cost (issue 6: an estimate within 5 ms of its sample becoming processable; one
PHINS epoch releases about five GX3 samples at once). What is constant is computed once: Φ,
Q_d, Γ/Δt and R at the nominal step (Van Loan; an irregular step's are computed for that step
and kept for the next step of the same length), each noise level's steady-state reference,
and the frozen matrices of the model's linearisation. A call (:meth:`LiveFilter.step`,
:meth:`LiveFilter.step_many`) validates its samples once, evaluates what does not depend on the
estimate for all of them at once (:meth:`~fusion.filters.full.FullModel.prepare`,
:meth:`~fusion.filters.seed.SeedModel.inputs`), runs per sample only what does — the full
model's flex terms at the previous estimate (the formulas of :meth:`FullModel.inputs
<fusion.filters.full.FullModel.inputs>` in float arithmetic), one step of the
:class:`~fusion.filters.model.InputQuadrature` rule, predict and Joseph update, one step of the
innovation monitor's recursions — and computes the outputs
(:func:`~fusion.filters.result.compute_outputs`) once over its samples. ``step_many`` gives the
records of consecutive ``step`` calls.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from scipy.linalg.lapack import dgesv

from fusion.errors import FusionError
from fusion.filters.engine import EngineOptions, Level
from fusion.filters.full import FullModel
from fusion.filters.kalman import joseph_update
from fusion.filters.monitor import InnovationMonitor
from fusion.filters.result import RECORD_KEYS, FusionEvent, compute_outputs
from fusion.filters.seed import SeedModel
from fusion.model.discretize import van_loan
from fusion.model.inputs import FIELDS, FusionInputs
from fusion.rowwise import cross_matrix_t

__all__ = ["LiveFilter", "StepQuadrature"]

GAP_CACHE = 8
"""Irregular step lengths whose Van Loan Φ, Q_d are kept."""


class LiveFilter:
    """One filter fed one sample (or one burst of samples) at a time (module docstring); ``model``
    from :func:`fusion.filters.build_model`.

    After a call, :attr:`x`, :attr:`P` are the posterior of its last sample (time :attr:`t_last`, s),
    :attr:`last` holds every output of that sample (sigmas, tilt, NIS, α, …) and :attr:`columns`
    those of all its samples, (L, …) arrays, with ``converged`` (L,) added. Models other than
    ``full`` and ``seed`` (exact types) take the generic path: ``model.inputs`` per sample and
    :func:`~fusion.filters.result.compute_outputs` per call.
    """

    def __init__(self, model, options: EngineOptions | None = None):
        self.model = model
        self.options = options = options or EngineOptions()
        lin = self.lin = model.linear
        self.disc = lin.discrete()
        self.quad = StepQuadrature(self.disc.G, self.disc.dt, lin.input_rows)
        self.monitor = InnovationMonitor(options.monitor, len(lin.monitor), lin.dt)
        self.period = max(1, int(round(options.monitor.adapt_period_s / lin.dt)))
        self._levels: dict[tuple[int, ...], Level] = {}
        self._lev = self.level
        self._inputs = _row_inputs(model)
        self._eye = np.eye(lin.n)
        self._gaps: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self.x: np.ndarray | None = None
        self.P: np.ndarray | None = None
        self._restart = False  # a divergence reset: the next step predicts from the prior state
        self.count = 0
        self.converged = False
        self.events: list[FusionEvent] = []
        self._outputs = _FloatOutputs(model) if type(model) in (FullModel, SeedModel) else None
        self._samples_out: list[dict] = []
        self._last: dict[str, np.ndarray] | None = None
        self._columns: dict[str, np.ndarray] | None = None
        self.nis = float("nan")
        self.t_last = -math.inf

    @property
    def level(self) -> Level:
        """Steady-state reference of the current noise level (its Q and R; the convergence test)."""
        mon = self.monitor
        key = (mon.ia, mon.ib, mon.ij)
        if key not in self._levels:
            self._levels[key] = Level(self.disc, mon.alpha, mon.beta, self.lin.monitor, mon.jitter_level)
        return self._levels[key]

    def step(self, sample) -> dict[str, list[float]]:
        """Filter one GX3 sample — a mapping (or object with attributes) of the :data:`fusion.model.inputs.FIELDS`
        for one time (``t_s`` a number, the others vectors) — and return its record (exactly
        :data:`fusion.filters.result.RECORD_KEYS`, lists of 3 floats). Everything else of the
        sample's output (sigmas, tilt, NIS, α) is in :attr:`last`."""
        return self.step_many((sample,))[0]

    def step_many(self, samples: Sequence | FusionInputs) -> list[dict[str, list[float]]]:
        """Filter a burst of GX3 samples in time order — a sequence of samples as :meth:`step` takes
        them, or a :class:`~fusion.model.inputs.FusionInputs` — and return their records; the same as
        calling :meth:`step` on each in turn (outputs of all of them in :attr:`columns`).

        Raises :class:`~fusion.errors.FusionError` (and filters none of the burst) when a sample
        lacks a field, has one of the wrong size or not finite, or is not later than the one before.
        """
        chunk = samples if isinstance(samples, FusionInputs) else _pack(samples)
        L = len(chunk)
        if L == 0:
            return []
        t = chunk.t_s.tolist()
        if t[0] <= self.t_last:
            raise FusionError(f"fusion input t_s must increase: {t[0]!r} after {self.t_last!r} (the sample before)")
        sl = self.lin.slices
        dv, dv_rows = sl["dv"], range(sl["dv"].stop - sl["dv"].start)
        rows = self._inputs.begin(chunk)
        outputs = self._outputs
        lin_rows = getattr(self.model, "linearisation_rows", None)  # the full model's linearisation error
        if lin_rows is not None:
            axis, lin_c = lin_rows(chunk)
            lin_aa, lin_s = np.outer(axis, axis), sl[self.model.linearisation_states]
        samples_out = []
        if outputs is not None:
            q, w_b, vel = chunk.q_b_to_w.tolist(), chunk.omega_b_radps.tolist(), chunk.vel_ned_mps.tolist()
        else:
            X, cov, var = np.empty((L, self.lin.n)), np.empty((L, 3, 3)), np.empty((L, self.lin.n))
        for k in range(L):
            self._advance(t[k], rows(k, self.x))
            mon = self.monitor
            jitter = mon.jitter_var.tolist()
            extra = {"nis": self.nis, "alpha": mon.alpha, "beta": mon.beta, "converged": self.converged}
            lin = None if lin_rows is None else float(lin_c[k] @ self.P[lin_s, lin_s] @ lin_c[k]) * lin_aa
            if outputs is None:
                X[k] = self.x
                cov[k] = self.P[dv, dv] + np.diag(mon.jitter_var) + (0.0 if lin is None else lin)
                var[k] = np.diag(self.P)
                samples_out.append(extra)
                continue
            c = (self.P[dv, dv] if lin is None else self.P[dv, dv] + lin).tolist()
            for i in dv_rows:
                c[i][i] += jitter[i]
            samples_out.append({**outputs(q[k], w_b[k], vel[k], self.x.tolist(), c, np.diag(self.P).tolist()),
                                **extra})
        self.t_last = t[-1]
        if outputs is None:
            cols = compute_outputs(self.model, chunk, X, cov, var[:, sl["bg"]], var[:, sl["ba"]])
            lists = {key: value.tolist() for key, value in cols.items()}
            for k, extra in enumerate(samples_out):
                extra.update({key: value[k] for key, value in lists.items()})
        self._samples_out = samples_out
        self._last = self._columns = None
        return [{key: out[key] for key in RECORD_KEYS} for out in samples_out]

    @property
    def last(self) -> dict[str, np.ndarray]:
        """Every output of the last sample filtered (:mod:`fusion.filters.result` columns, NIS, α, β)
        as arrays; empty before the first."""
        if self._last is None:
            out = self._samples_out[-1] if self._samples_out else {}
            self._last = {key: np.asarray(value, dtype=float) for key, value in out.items() if key != "converged"}
        return self._last

    @property
    def columns(self) -> dict[str, np.ndarray]:
        """The outputs of every sample of the last call, (L, …) arrays, and ``converged`` (L,) bool."""
        if self._columns is None:
            outs = self._samples_out
            self._columns = {key: np.array([o[key] for o in outs], dtype=bool if key == "converged" else float)
                             for key in (outs[0] if outs else ())}
        return self._columns

    def _transition(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        """Φ, Q_d (α = 1) over an irregular step of ``h`` s (Van Loan), kept for the next such step."""
        if h not in self._gaps:
            if len(self._gaps) >= GAP_CACHE:
                self._gaps.pop(next(iter(self._gaps)))
            self._gaps[h] = van_loan(self.lin.F, self._eye, self.lin.Qc, h)
        return self._gaps[h]

    def _advance(self, t: float, row: tuple) -> None:
        """Filter one sample at time ``t`` s with its inputs ``row`` = (u, level, y) (see :func:`_row_inputs`)."""
        lin, disc, mon, lev = self.lin, self.disc, self.monitor, self._lev
        u, level_in, y = row
        b, h, irregular, eps2 = self.quad(t, u, level_in)
        if self.x is None:
            x_pred, P_pred = np.zeros(lin.n), lin.P0.copy()
            self.events.append(FusionEvent(t, "start", f"{lin.name} live filter started"))
        else:
            Phi, Q = disc.Phi, lev.Q
            if irregular:
                Phi, Qd = self._transition(h)
                Q = lev.alpha * Qd
                self.events.append(FusionEvent(t, "gap", f"step of {h:.4f} s propagated exactly"))
            x_prev = np.zeros(lin.n) if self._restart else self.x
            self._restart = False
            x_pred = Phi @ x_prev + b
            P_pred = Phi @ self.P @ Phi.T + Q
            P_pred = 0.5 * (P_pred + P_pred.T)
        self.x, self.P, nu, S, _ = joseph_update(x_pred, P_pred, y, disc.H, lev.R, self._eye, _solve)
        M = lin.monitor
        alarm, T, self.nis = _observe(mon, M @ nu, M @ S @ M.T, self.converged)
        if eps2 is not None:
            mon.jit_sum += eps2
            mon.jit_count += 1
        if alarm:
            self.P = lin.P0.copy()
            self._restart = True  # the next step predicts from the prior state (as the engine's reset)
            self.converged = False
            mon.diverged()
            self.events.append(FusionEvent(t, "divergence", f"innovation test T = {T:.0f}; covariance re-initialised"))
        elif not self.converged and not irregular and (self.count + 1) % self.options.converge_check == 0 and \
                lev.excess_harm(self.P - lev.ss.P_post, lin.slices["dv"]) < self.options.converge_tol:
            self.converged = True
            self.events.append(FusionEvent(t, "converged",
                                           f"covariance near its steady state (alpha = {lev.alpha:.3g})"))
        self.count += 1
        if self.count % self.period == 0:
            if mon.end_period():
                self.events.append(FusionEvent(t, "adapt", f"alpha = {mon.alpha:.3g}, beta = {mon.beta:.3g}, "
                                                           f"jitter = {np.sqrt(mon.jitter_level) * 1e3:.2g} mm/s"))
            self._lev = self.level


def _solve(S: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``S⁻¹ B`` by LAPACK's gesv (what :func:`numpy.linalg.solve` runs, without its checks)."""
    _, _, X, info = dgesv(S, B)
    if info != 0:
        raise FusionError(f"innovation covariance singular (LAPACK gesv info {info}): is R positive definite?")
    return X


def _observe(mon: InnovationMonitor, nu: np.ndarray, S: np.ndarray, use: bool) -> tuple[bool, float, float]:
    """:meth:`InnovationMonitor.observe` of one innovation ``nu`` (m,) of covariance ``S`` (m, m):
    the same statistics and alarm rule, the monitor's state updated alike (``use``: count it toward
    the adaptation). Returns (alarm, T, NIS)."""
    if len(nu) == 2:
        (s00, s01), (s10, s11) = S.tolist()
        det = s00 * s11 - s01 * s10
        S_inv = np.array([[s11 / det, -s01 / det], [-s10 / det, s00 / det]])
    else:
        S_inv = np.linalg.inv(S)
    a = mon.a
    lp = (1.0 - a) * nu + a * mon.lp                       # the low-pass filter, one sample
    nis = float(nu @ S_inv @ nu)
    T = float(lp @ S_inv @ lp) / mon.c
    alarm = False
    if mon.holdoff > 0:                                    # an alarm is held off: the run is not counted
        mon.holdoff -= 1
    elif T > mon.threshold:
        run = mon.above + 1
        alarm = run >= mon.hold
        mon.above = 0 if alarm else run
    else:
        mon.above = 0
    if use and mon.options.adapt:
        mon.sum_nis += nis
        mon.sum_T += T
        mon.count += 1
    mon.lp = lp
    return alarm, T, nis


class StepQuadrature:
    """:class:`fusion.filters.model.InputQuadrature` one sample at a time: the same rule (Adams–Moulton
    3, trapezoid after a start or an irregular step), step length test and unresolved-motion
    estimate, in float arithmetic; G (n, n) is Γ/Δt, ``rows`` the leading states with inputs."""

    def __init__(self, G: np.ndarray, dt: float, rows: int, tolerance: float = 0.25):
        self.G = np.ascontiguousarray(G[:, :rows])
        self.dt, self.rows, self.tolerance = dt, rows, tolerance
        self.count = 0
        self.t_prev = 0.0
        self.hist: tuple = ()
        self.regular1 = self.regular2 = False                # the previous two steps regular?
        self.level_prev: np.ndarray | None = None

    def __call__(self, t: float, u: list[float], level: np.ndarray | None = None
                 ) -> tuple[np.ndarray, float, bool, np.ndarray | None]:
        """Increment ``b`` (n,) over the step ending at ``t`` s for the input rates ``u`` (``rows``
        floats) and levels (n,) or None; the step length (s; 0 for the first sample), whether it is
        irregular, and the unresolved-motion estimate ``ε̂²`` (3,) (None where undefined)."""
        first = self.count == 0
        h = 0.0 if first else t - self.t_prev
        regular = first or abs(h - self.dt) <= self.tolerance * self.dt
        u1, u2, u3 = (u, u, u) if first else self.hist
        am3 = regular and self.regular1 and self.count >= 2
        if am3:
            avg = [(5.0 * p + 8.0 * q - r) * (1.0 / 12.0) for p, q, r in zip(u, u1, u2, strict=True)]
        else:
            avg = [0.5 * (p + q) for p, q in zip(u, u1, strict=True)]
        b = np.zeros(self.G.shape[0]) if first else self.G @ np.array([h * v for v in avg])
        eps2 = None
        if am3 and self.regular2 and self.count >= 3:
            eps2 = np.array([((h / 24.0) * (u[i] - 3.0 * u1[i] + 3.0 * u2[i] - u3[i])) ** 2 for i in range(3)])
        if level is not None:
            level = level[:self.rows]
            if not first:
                b[:self.rows] += level - self.level_prev
            self.level_prev = level.copy()
        self.count += 1
        self.t_prev = t
        self.hist = (u, u1, u2)
        self.regular2, self.regular1 = self.regular1, regular
        return b, h, not regular, eps2


_NAMES = list(FIELDS)
"""Layout of a packed sample row: the FIELDS in order."""
_SIZES = list(FIELDS.values())
_WIDTH = sum(_SIZES)
_COLUMNS = {name: slice(start, start + w) for name, start, w in
            zip(_NAMES, np.cumsum([0] + _SIZES[:-1]).tolist(), _SIZES, strict=True)}


def _pack(samples: Sequence) -> FusionInputs:
    """The samples (mappings or objects with the :data:`~fusion.model.inputs.FIELDS`) as validated inputs:
    one (L, 23) array checked at once, the fields views of its columns."""
    L = len(samples)
    rows = np.empty((L, _WIDTH))
    for i, sample in enumerate(samples):
        parts = []
        for name in FIELDS:
            try:
                value = sample[name] if isinstance(sample, Mapping) else getattr(sample, name)
            except (KeyError, AttributeError):
                raise FusionError(f"live fusion sample {i} has no field {name!r}") from None
            try:
                parts.append(np.asarray(value, dtype=float).reshape(-1))
            except (TypeError, ValueError):
                raise FusionError(f"live fusion sample {i}: field {name} = {value!r} is not numbers") from None
        if [p.size for p in parts] != _SIZES:
            bad = next(name for name, p in zip(FIELDS, parts, strict=True) if p.size != FIELDS[name])
            raise FusionError(f"live fusion sample {i}: field {bad} must hold {FIELDS[bad]} numbers, "
                              f"got {parts[_NAMES.index(bad)].size}")
        rows[i] = np.concatenate(parts)
    chunk = object.__new__(FusionInputs)
    for name, cols in _COLUMNS.items():
        object.__setattr__(chunk, name, rows[:, cols] if FIELDS[name] > 1 else rows[:, cols.start])
    if not np.all(np.isfinite(rows)) or (L > 1 and np.any(np.diff(chunk.t_s) <= 0.0)):
        FusionInputs(**{name: getattr(chunk, name) for name in FIELDS})  # raises, naming field and row
    return chunk


def _row_inputs(model):
    """The model's inputs sample by sample: ``begin(chunk)`` returns ``row(k, x)`` → (u, level, y) —
    the input rates of the ``input_rows`` leading states (floats), the levels (n,) or None, and the
    measurement (m,) of sample ``k`` linearised at the estimate ``x`` (n,) of the sample before (None
    at the start), as ``model.inputs`` gives them."""
    if type(model) is FullModel:
        return _FullRows(model)
    if type(model) is SeedModel:
        return _LinearRows(model)
    return _GenericRows(model)


class _GenericRows:
    """Any model: ``model.inputs`` on a one-sample chunk."""

    def __init__(self, model):
        self.model, self.rows = model, model.linear.input_rows

    def begin(self, chunk: FusionInputs):
        def row(k: int, x: np.ndarray | None) -> tuple:
            u, level, y = self.model.inputs(chunk.slice(k, k + 1), None if x is None else x[None])
            return u[0, :self.rows].tolist(), None if level is None else level[0], y[0]
        return row


class _LinearRows(_GenericRows):
    """A model whose inputs do not depend on the linearisation point (seed): all samples at once."""

    def begin(self, chunk: FusionInputs):
        u, level, y = self.model.inputs(chunk)
        u = u[:, :self.rows].tolist()
        return lambda k, x: (u[k], None if level is None else level[k], y[k])


def _cross(a, b) -> list[float]:
    a0, a1, a2 = a
    b0, b1, b2 = b
    return [a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0]


def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _matvec(A, v) -> list[float]:
    v0, v1, v2 = v
    return [a0 * v0 + a1 * v1 + a2 * v2 for a0, a1, a2 in A]


def _diag_congruence(A, P) -> list[float]:
    """diag(A P Aᵀ) of 3 × 3 ``A``, ``P`` (summed as :func:`fusion.filters.result.compute_outputs` does)."""
    (p00, p01, p02), (p10, p11, p12), (p20, p21, p22) = P
    out = []
    for a0, a1, a2 in A:
        out.append((a0 * p00 + a1 * p10 + a2 * p20) * a0 + (a0 * p01 + a1 * p11 + a2 * p21) * a1
                   + (a0 * p02 + a1 * p12 + a2 * p22) * a2)
    return out


def _tilt(s, r, r2: float) -> list[float]:
    """:func:`fusion.rowwise.tilt_from_displacement` of one displacement ``s`` for the pole ``r`` (``r2 = |r|²``)."""
    e = [r[0] + s[0], r[1] + s[1], r[2] + s[2]]
    axis = [-c for c in _cross(e, r)]
    sin_angle = math.sqrt(_dot(axis, axis))
    angle = math.atan2(sin_angle, _dot(e, r))
    scale = angle / sin_angle if sin_angle > 0.0 else 1.0 / r2
    return [c * scale for c in axis]


def _rotation(v) -> tuple[float, float]:
    """Rodrigues coefficients ``a = sin θ/θ``, ``c = (1 − cos θ)/θ²`` of a rotation vector ``v``
    (series below 1e-4 rad, as :func:`fusion.rowwise.rotate_by`)."""
    theta2 = _dot(v, v)
    theta = math.sqrt(theta2)
    if theta < 1e-4:
        return 1.0 - theta2 / 6.0, 0.5 - theta2 / 24.0
    return math.sin(theta) / theta, (1.0 - math.cos(theta)) / theta**2


def _rotate(v, ac: tuple[float, float], x) -> list[float]:
    """``Exp(v) x = x + a v×x + c v×(v×x)`` (``ac`` from :func:`_rotation`)."""
    a, c = ac
    vx = _cross(v, x)
    return [p + a * q + c * z for p, q, z in zip(x, vx, _cross(v, vx), strict=True)]


class _FullRows:
    """:meth:`FullModel.inputs <fusion.filters.full.FullModel.inputs>` for one sample at the
    previous estimate, in floats: the flex tilt from the displacement, the tip's specific force,
    rate and position rotated by it, the transport and gravity terms, and the gyro-bias row; the
    parts without the estimate from :meth:`FullModel.prepare`."""

    def __init__(self, model: FullModel):
        self.model = model
        self.R = model.R_mu_b.tolist()
        self.r = model.pole.tolist()
        self.C_s = model.C_s.tolist()
        self.bg_row = (model.R_mu_b.T @ cross_matrix_t(model.pole)).T.tolist()  # y += (this) δb_g
        self.r2 = float(model.pole @ model.pole)

    def begin(self, chunk: FusionInputs):
        pre = self.model.prepare(chunk)
        w, f_tip, rigid, wb_r = (pre[key].tolist() for key in ("w", "f_tip", "rigid", "wb_r"))
        w_b = chunk.omega_b_radps.tolist()
        return lambda k, x: self._row(w[k], f_tip[k], rigid[k], wb_r[k], w_b[k], x)

    def _row(self, w, f_tip, rigid, wb_r, w_b, x) -> tuple:
        r = self.r
        y = np.zeros(6)
        if x is None:
            y[0:3] = [c - d for c, d in zip(_cross(w, r), wb_r, strict=True)]
            return [f - g for f, g in zip(f_tip, rigid, strict=True)] + [0.0, 0.0, 0.0], None, y
        xs = x.tolist()
        dv, s, dbg, dba = xs[0:3], xs[3:6], xs[6:9], xs[9:12]
        tilt = _tilt(s, r, self.r2)
        ac = _rotation(tilt)
        Rdba, Rdbg = _matvec(self.R, dba), _matvec(self.R, dbg)
        f_b = _rotate(tilt, ac, [a - b for a, b in zip(f_tip, Rdba, strict=True)])
        w_f = _rotate(tilt, ac, [a - b for a, b in zip(w, Rdbg, strict=True)])
        e = _rotate(tilt, ac, r)
        transport, spin_s, Cs_s = _cross(w_b, dv), _cross(w_b, s), _matvec(self.C_s, s)
        u = [-transport[i] - Cs_s[i] + Rdba[i] + (f_b[i] - rigid[i]) for i in range(3)] + [-c for c in spin_s]
        ew = _cross(w_f, e)
        y[0:3] = [q + (p - z) for q, p, z in zip(_matvec(self.bg_row, dbg), ew, wb_r, strict=True)]
        return u, None, y


class _FloatOutputs:
    """:func:`fusion.filters.result.compute_outputs` of one sample in floats, for the seed and full
    models: Δv and the biases from the state (``state_parts``), the Microstrain's world velocity
    (:func:`fusion.model.deltas.mu_world_velocity`), the ADV head's motion delta with its Jacobian
    (:func:`fusion.model.deltas.head_delta_v`, flexed for the full model) and world velocity, and the 1σ
    of each (the Δv covariance carried through ``R_bw`` and ``R_bw M``)."""

    def __init__(self, model):
        g = model.geometry
        sl = model.linear.slices
        self.flex = "s" in sl
        self.sl = sl
        self.lever, self.adv_lever = g.lever_arm_m.tolist(), g.adv_lever_arm_m.tolist()
        self.r, self.r_a = (g.lever_arm_m - g.pivot_m).tolist(), (g.adv_lever_arm_m - g.pivot_m).tolist()
        self.r2 = float(g.pole_m @ g.pole_m)
        self.bg, self.ba = g.gyro_bias_radps.tolist(), g.accel_bias_mps2.tolist()
        self.var_v = model.noise.phins_velocity_mps**2

    def __call__(self, q, w_b, vel, x: list[float], cov: list[list[float]], var: list[float]) -> dict:
        """Outputs of state ``x`` (n) at a sample of attitude ``q`` (4), body rate ``w_b`` and velocity
        ``vel`` (3); ``cov`` the Δv covariance (3 × 3), ``var`` the state variances (n)."""
        sl = self.sl
        dv = x[sl["dv"]]
        n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        w, qx, qy, qz = q[0] / n, q[1] / n, q[2] / n, q[3] / n
        R = [[1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - w * qz), 2.0 * (qx * qz + w * qy)],
             [2.0 * (qx * qy + w * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz - w * qx)],
             [2.0 * (qx * qz - w * qy), 2.0 * (qy * qz + w * qx), 1.0 - 2.0 * (qx * qx + qy * qy)]]
        rel = [a + b for a, b in zip(_cross(w_b, self.lever), dv, strict=True)]
        v_mu = [a + b for a, b in zip(vel, _matvec(R, rel), strict=True)]
        r, r_a = self.r, self.r_a
        if self.flex:
            tilt = _tilt(x[sl["s"]], r, self.r2)
            ac = _rotation(tilt)
            e, e_a = _rotate(tilt, ac, r), _rotate(tilt, ac, r_a)
            c = [a - b for a, b in zip(dv, _cross(w_b, [e[i] - r[i] for i in range(3)]), strict=True)]
        else:
            tilt, e, e_a, c = [0.0, 0.0, 0.0], r, r_a, dv
        e2 = _dot(e, e)
        omega_f = [v / e2 for v in _cross(e, c)]
        if self.flex:
            norm = math.sqrt(e2)
            e_hat = [v / norm for v in e]
            along = 0.5 * _dot(_cross(tilt, omega_f), e_hat)
            omega_f = [omega_f[i] - along * e_hat[i] for i in range(3)]
        dv_adv = _cross(omega_f, e_a)
        if self.flex:
            dv_adv = [a + b for a, b in zip(dv_adv, _cross(w_b, [e_a[i] - r_a[i] for i in range(3)]), strict=True)]
        ea_e = _dot(e_a, e)
        M = [[-(e[i] * e_a[j] - (ea_e if i == j else 0.0)) / e2 for j in range(3)] for i in range(3)]
        rel_adv = [a + b for a, b in zip(_cross(w_b, self.adv_lever), dv_adv, strict=True)]
        v_adv = [a + b for a, b in zip(vel, _matvec(R, rel_adv), strict=True)]
        RM = [[R[i][0] * M[0][j] + R[i][1] * M[1][j] + R[i][2] * M[2][j] for j in range(3)] for i in range(3)]
        sigma_v_mu = [math.sqrt(v + self.var_v) for v in _diag_congruence(R, cov)]
        sigma_v_adv = [math.sqrt(v + self.var_v) for v in _diag_congruence(RM, cov)]
        var_bg, var_ba = var[sl["bg"]], var[sl["ba"]]
        return {"dv_b_mps": dv, "sigma_dv_b_mps": [math.sqrt(cov[i][i]) for i in range(3)], "cov_dv_b": cov,
                "v_mu_ned_mps": v_mu, "sigma_v_mu_ned_mps": sigma_v_mu, "v_adv_ned_mps": v_adv,
                "sigma_v_adv_ned_mps": sigma_v_adv,
                "gyro_bias_radps": [a + b for a, b in zip(self.bg, x[sl["bg"]], strict=True)],
                "sigma_gyro_bias_radps": [math.sqrt(v) for v in var_bg],
                "accel_bias_mps2": [a + b for a, b in zip(self.ba, x[sl["ba"]], strict=True)],
                "sigma_accel_bias_mps2": [math.sqrt(v) for v in var_ba], "flex_tilt_rad": tilt}
