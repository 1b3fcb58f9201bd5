"""The offline filter engine: forward Kalman filter and RTS smoother over chunks of arrays.

Both models are linear with constant matrices (:mod:`fusion.filters.model`), so once the
covariance has converged the Kalman gain is the steady-state one and a whole run of samples
is one linear recursion (:class:`fusion.filters.kalman.LinearRecursion`) — no Python loop per
sample. The engine switches between two modes:

* **exact**: the textbook filter sample by sample (predict, Joseph update) with the covariance
  propagated — from the start (``P0``), after a divergence reset, and across irregular steps
  (gaps: Φ and Q by Van Loan for that step). It hands over to steady mode once the remaining
  covariance excess ``E = P − P_ss`` could never — propagated under the steady gain,
  ``A^j E A^jᵀ`` — add more than ``converge_tol`` (relative) to the Δv or the innovation
  variance. Weakly observable directions (a constant flex tilt against an accelerometer
  bias) may keep an excess for hours; the reported covariance carries it, ``P_ss + A^j E A^jᵀ``,
  exact for the steady gain (the Joseph form holds for any gain).
* **steady**: the steady-state gain of the current noise level (α, β and the unresolved-motion
  jitter, :mod:`fusion.filters.monitor`), vectorised.

The innovation monitor (:mod:`fusion.filters.monitor`) sees every innovation; at the end of
each adaptation period it may move α, β (or the jitter) to another rung: the filter takes the
new level's steady gain at once and its covariance moves there exactly (the difference is
carried as an excess). A divergence alarm re-initialises the covariance to ``P0`` and the state to the prior (zero:
the diverged estimate is what failed; the live filter, which linearises at its own estimate,
never recovered with it kept — NIS 1e27 after hand rotations on a deck run, issue 15) and
records an event.

Smoothing: :class:`Smoother` keeps the forward results and runs the RTS recursion backward
(steady segments vectorised, exact ones step by step, the segment boundaries exactly; the
smoothed covariance of steady segments in the two-filter form, so that a forward excess is
combined with the backward information correctly). With ``lag`` set it emits, in batches, all
but the last ``lag`` samples (a fixed-lag smoother: bounded memory, truncated ``lag`` after
each emitted sample); with ``lag=None`` it waits for the end of the data (exact RTS).

Work proceeds in blocks of some 16 k samples (:data:`fusion.filters.BLOCK`): large arrays cost
more in page faults than the arithmetic on them.

Nonlinear terms (full model) are evaluated at a linearisation point; :class:`Pipeline` runs
``iterations`` forward passes, each linearised at the previous pass's forward (causal)
estimate, the first at zero flex and the prior biases.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from fusion.filters.kalman import LinearRecursion, predict, steady_state, update
from fusion.filters.model import InputQuadrature
from fusion.filters.monitor import InnovationMonitor, MonitorOptions
from fusion.filters.result import FusionEvent, FusionResult, compute_outputs
from fusion.filters.smoother import SteadySmoother, decay_grid, grid_parts, rts_step
from fusion.model.discretize import van_loan
from fusion.model.inputs import FusionInputs

__all__ = ["EMIT_MIN", "EngineOptions", "ForwardFilter", "Pipeline", "Smoother"]

EMIT_MIN = 131_072
"""Fewest samples the fixed-lag smoother emits at a time."""


@dataclass(frozen=True)
class EngineOptions:
    """Engine settings: the monitor's, and the hand-over to steady mode (tolerance, checked every
    ``converge_check`` samples)."""

    monitor: MonitorOptions = field(default_factory=MonitorOptions)
    converge_tol: float = 0.05
    converge_check: int = 50


class Level:
    """Steady-state filter (and lazily smoother) of one noise level: Q × α, R × β plus the jitter
    variance on the gyro motion-delta rows."""

    def __init__(self, disc, alpha: float, beta: float, monitor: np.ndarray, jitter: float = 0.0):
        self.alpha, self.beta, self.jitter = alpha, beta, jitter
        self.Q, self.R = alpha * disc.Qd, beta * disc.R
        self.R[:3, :3] += jitter * np.eye(3)  # unresolved motion seen by the gyro motion delta rows
        self.ss = steady_state(disc.Phi, self.Q, disc.H, self.R)
        n = disc.Phi.shape[0]
        self.K = self.ss.K
        self.IKH = np.eye(n) - self.K @ disc.H
        self.rec = LinearRecursion(self.ss.A)
        self.M = monitor
        self.MH = monitor @ disc.H
        self.Sg_inv = np.linalg.inv(monitor @ self.ss.S @ monitor.T)
        self._disc = disc
        self._smoother: SteadySmoother | None = None
        self._powers: list[np.ndarray] | None = None

    def excess_harm(self, E: np.ndarray, dv: slice) -> float:
        """How much a covariance excess ``E`` over the steady posterior would ever add, under the
        steady gain, to the Δv variance and to the innovation variance: the largest ratio over
        ``A^j E A^jᵀ`` for j = 0, 1, 2, 4, … 2²² (relative to the steady values)."""
        if self._powers is None:
            powers = [np.eye(len(E)), self.ss.A]
            for _ in range(22):
                powers.append(powers[-1] @ powers[-1])
            self._powers = powers
        H = self.M @ self._disc.H
        p_dv = np.diag(self.ss.P_post)[dv]
        s_mon = np.diag(self.M @ self.ss.S @ self.M.T)
        worst = 0.0
        for B in self._powers:
            Ej = B @ E @ B.T
            worst = max(worst, float(np.max(np.diag(Ej)[dv] / p_dv)), float(np.max(np.diag(H @ Ej @ H.T) / s_mon)))
        return worst

    @property
    def smoother(self) -> SteadySmoother:
        if self._smoother is None:
            self._smoother = SteadySmoother(self.ss, self._disc.Phi)
        return self._smoother


@dataclass
class Segment:
    """Samples ``[start, stop)`` (global indices) of one covariance kind: steady at ``level``, or
    exact with stored posteriors ``P_f``, priors ``P_p`` and transitions ``Phi`` into each sample."""

    start: int
    stop: int
    level: Level
    P_f: np.ndarray | None = None
    P_p: np.ndarray | None = None
    Phi: np.ndarray | None = None
    excess: np.ndarray | None = None
    """Steady segments: posterior covariance above the steady state at the sample *before* the
    segment; it decays as ``A^j E A^jᵀ``."""
    _excess_grid: tuple | None = None

    def last_posterior(self) -> np.ndarray:
        """Forward posterior covariance (n, n) at the segment's last sample."""
        if self.P_f is not None:
            return self.P_f[-1]
        P = self.level.ss.P_post
        if self.excess is None:
            return P
        B = np.linalg.matrix_power(self.level.ss.A, self.stop - self.start)
        return P + B @ self.excess @ B.T

    def excess_grid(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Forward covariance above the steady state, ``A^{j+1} E A^{j+1}ᵀ`` at the segment's row
        ``j``, on a grid (:func:`~fusion.filters.smoother.decay_grid`); None without excess."""
        if self.excess is None:
            return None
        if self._excess_grid is None:
            A = self.level.ss.A
            self._excess_grid = (decay_grid(A, A @ self.excess @ A.T, self.stop - self.start, self.level.ss.P_post),)
        return self._excess_grid[0]


@dataclass
class ForwardBlock:
    """Forward results of one chunk: posteriors ``x_f`` and priors ``x_p`` (L, n), ``nis``,
    ``alpha``, ``beta`` (L,), the unresolved-motion variance ``jitter`` (L, 3) m²/s² per axis of b,
    segments, and the events raised in it."""

    start: int
    x_f: np.ndarray
    x_p: np.ndarray
    nis: np.ndarray
    alpha: np.ndarray
    beta: np.ndarray
    jitter: np.ndarray
    segments: list[Segment]
    events: list[FusionEvent]
    linearised: bool = False
    """Whether the chunk was linearised at an estimate (``x_lin``) rather than at zero."""


class ForwardFilter:
    """Forward pass of ``model`` over consecutive chunks (module docstring)."""

    def __init__(self, model, options: EngineOptions | None = None,
                 levels: dict[tuple[int, ...], Level] | None = None):
        self.model = model
        self.options = options = options or EngineOptions()
        lin = model.linear
        self.lin, self.disc = lin, lin.discrete()
        self.M = lin.monitor
        self.quad = InputQuadrature(self.disc.G, self.disc.dt, lin.input_rows)
        self.monitor = InnovationMonitor(options.monitor, len(lin.monitor), lin.dt)
        self._levels = {} if levels is None else levels  # (α, β, jitter rungs) → Level; may be shared
        self.level = self._level()
        self.period = max(1, int(round(options.monitor.adapt_period_s / lin.dt)))
        self.count = 0
        self.x: np.ndarray | None = None
        self.P: np.ndarray | None = None
        self.excess: np.ndarray | None = None
        self._irregular_cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def _level(self) -> Level:
        mon = self.monitor
        key = (mon.ia, mon.ib, mon.ij)
        if key not in self._levels:
            self._levels[key] = Level(self.disc, mon.alpha, mon.beta, self.M, mon.jitter_level)
        return self._levels[key]

    def _transition(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        key = round(h, 6)
        if key not in self._irregular_cache:
            self._irregular_cache[key] = van_loan(self.lin.F, np.eye(self.lin.n), self.lin.Qc, h)
        return self._irregular_cache[key]

    def process(self, chunk: FusionInputs, x_lin: np.ndarray | None = None, prepared=None) -> ForwardBlock:
        """Filter the samples of ``chunk`` (linearised at ``x_lin`` (L, n) if given; ``prepared``:
        the model's :meth:`prepare` of the chunk)."""
        u, level_in, y = self.model.inputs(chunk, x_lin, prepared)
        b, h, irregular = self.quad(chunk.t_s, u, level_in)
        L, n = len(chunk), self.lin.n
        out = ForwardBlock(self.count, np.empty((L, n)), np.empty((L, n)), np.empty(L), np.empty(L), np.empty(L),
                           np.empty((L, 3)), [], [], x_lin is not None)
        self._jit = self.quad.jitter
        t = chunk.t_s
        i = 0
        while i < L:
            if self.P is not None or irregular[i] or self.x is None:
                if self.P is None and self.x is not None:  # an irregular step interrupts steady mode
                    self.P = self._posterior()
                    self.excess = None
                period_end = self._period_end(out.start + i) - out.start
                j = self._exact(i, min(L, period_end), t, b, y, h, irregular, out)
                self.count = out.start + j
                if j == period_end and self.monitor.end_period():
                    self._change_level(out, float(t[j - 1]))
            else:
                nxt = np.flatnonzero(irregular[i:])
                j = self._steady(i, i + int(nxt[0]) if len(nxt) else L, t, b, y, out)
                self.count = out.start + j
            i = j
        return out

    def _period_end(self, k: int) -> int:
        """Global index of the first sample after the adaptation period holding sample ``k``."""
        return (k // self.period + 1) * self.period

    def _change_level(self, out: ForwardBlock, t: float) -> None:
        old, self.level = self.level, self._level()
        if self.P is None:  # steady mode: carry the actual covariance over as an excess
            self.excess = old.ss.P_post - self.level.ss.P_post + (0.0 if self.excess is None else self.excess)
        mon = self.monitor
        out.events.append(FusionEvent(t, "adapt", f"alpha = {mon.alpha:.3g}, beta = {mon.beta:.3g}, "
                                                  f"jitter = {np.sqrt(mon.jitter_level) * 1e3:.2g} mm/s"))

    def _posterior(self) -> np.ndarray:
        P = self.level.ss.P_post
        return P.copy() if self.excess is None else P + self.excess

    def _record(self, out: ForwardBlock, lo: int, hi: int, nis: np.ndarray) -> None:
        out.nis[lo:hi] = nis
        out.alpha[lo:hi] = self.level.alpha
        out.beta[lo:hi] = self.level.beta
        out.jitter[lo:hi] = self.monitor.jitter_var
        self.monitor.observe_jitter(self._jit[lo:hi])

    def _reset(self, out: ForwardBlock, t: float, why: str) -> None:
        self.P = self.lin.P0.copy()
        self.x = np.zeros(self.lin.n)  # the diverged estimate goes too: the next step starts from the prior
        self.excess = None
        self.monitor.diverged()
        out.events.append(FusionEvent(t, "divergence", f"{why}; covariance re-initialised"))

    def _steady(self, i: int, j: int, t: np.ndarray, b: np.ndarray, y: np.ndarray, out: ForwardBlock) -> int:
        """Steady-state filter over ``[i, j)`` in one recursion; the monitor then walks it period by
        period, and a divergence alarm or a new noise level cuts it short (return: where it stopped)."""
        lev, disc = self.level, self.disc
        ri, my = self.lin.input_rows, self.lin.measured_rows
        bb = b[i:j]
        c = bb[:, :ri] @ lev.IKH[:, :ri].T + y[i:j, :my] @ lev.K[:, :my].T
        xs = lev.rec.run(c, self.x)
        xp = np.empty_like(xs)
        xp[0] = disc.Phi @ self.x
        xp[1:] = xs[:-1] @ disc.Phi.T
        xp += bb
        nu = y[i:j, :my] @ self.M[:, :my].T - xp @ lev.MH.T
        k, alarm, changed = i, None, False
        while k < j:
            pe = self._period_end(out.start + k) - out.start
            stop = min(j, pe)
            obs = self.monitor.observe(nu[k - i:stop - i], lev.Sg_inv)
            if obs.alarm is not None:
                alarm, stop = obs, k + obs.alarm + 1
                self._record(out, k, stop, obs.nis[:stop - k])
                k = stop
                break
            self._record(out, k, stop, obs.nis)
            k = stop
            if stop == pe and self.monitor.end_period():
                changed = True
                break
        n = k - i
        out.x_f[i:k], out.x_p[i:k] = xs[:n], xp[:n]
        out.segments.append(Segment(out.start + i, out.start + k, lev, excess=self.excess))
        self.x = xs[n - 1].copy()
        if self.excess is not None:
            B = np.linalg.matrix_power(lev.ss.A, n)
            self.excess = B @ self.excess @ B.T
            if np.max(np.abs(np.diag(self.excess)) / np.diag(lev.ss.P_post)) < 1e-3:
                self.excess = None
        if alarm is not None:
            self._reset(out, float(t[k - 1]), f"innovation test T = {alarm.T[alarm.alarm]:.0f} held "
                                              f"{self.options.monitor.alarm_hold_s:g} s")
        elif changed:
            self.count = out.start + k
            self._change_level(out, float(t[k - 1]))
        return k

    def _exact(self, i: int, j: int, t: np.ndarray, b: np.ndarray, y: np.ndarray, h: np.ndarray,
               irregular: np.ndarray, out: ForwardBlock) -> int:
        lin, disc, opt = self.lin, self.disc, self.options
        lev = self.level
        M = self.M
        m = len(M)
        L = j - i
        P_f, P_p, Phis = np.empty((L, lin.n, lin.n)), np.empty((L, lin.n, lin.n)), np.empty((L, lin.n, lin.n))
        nu = np.empty((L, m))
        S_inv = np.empty((L, m, m))
        dv = lin.slices["dv"]
        stop, converged = j, False
        for k in range(i, j):
            r = k - i
            if self.x is None:
                Phi = np.eye(lin.n)
                x_pred, P_pred = np.zeros(lin.n), lin.P0.copy()
                out.events.append(FusionEvent(float(t[k]), "start", f"{lin.name} filter started"))
            else:
                if irregular[k]:
                    Phi, Qd = self._transition(h[k])
                    Q = lev.alpha * Qd
                    out.events.append(FusionEvent(float(t[k]), "gap", f"step of {h[k]:.4f} s propagated exactly"))
                else:
                    Phi, Q = disc.Phi, lev.Q
                x_pred, P_pred = predict(self.x, self.P, Phi, Q, b[k])
            upd = update(x_pred, P_pred, y[k], disc.H, lev.R)
            self.x, self.P = upd.x, upd.P
            out.x_f[k], out.x_p[k] = upd.x, x_pred
            P_f[r], P_p[r], Phis[r] = upd.P, P_pred, Phi
            nu[r] = M @ upd.nu
            S_inv[r] = np.linalg.inv(M @ upd.S @ M.T)
            # every converge_check-th sample of the run, as the live filter counts them (not from the reset)
            if (out.start + k + 1) % opt.converge_check == 0 and not irregular[k] and \
                    lev.excess_harm(upd.P - lev.ss.P_post, dv) < opt.converge_tol:
                stop, converged = k + 1, True
                break
        k = stop - i
        obs = self.monitor.observe(nu[:k], S_inv[:k], use=False)
        if obs.alarm is not None:
            k = obs.alarm + 1
            stop = i + k
            self.x = out.x_f[stop - 1].copy()
        self._record(out, i, stop, obs.nis[:k])
        out.segments.append(Segment(out.start + i, out.start + stop, lev, P_f[:k], P_p[:k], Phis[:k]))
        if obs.alarm is not None:
            self._reset(out, float(t[stop - 1]), f"innovation test T = {obs.T[obs.alarm]:.0f}")
        elif converged:
            self.excess = self.P - lev.ss.P_post
            self.P = None
            out.events.append(FusionEvent(float(t[stop - 1]), "converged",
                                          f"steady-state gain from here (alpha = {lev.alpha:.3g})"))
        return stop

class Smoother:
    """Backward RTS pass over the forward blocks of a :class:`ForwardFilter` (module docstring)."""

    def __init__(self, model, forward: ForwardFilter, lag: int | None, options: EngineOptions | None = None):
        self.model, self.forward, self.lag = model, forward, lag
        self.options = options or forward.options
        self.blocks: list[tuple[FusionInputs, ForwardBlock]] = []

    def push(self, chunk: FusionInputs, block: ForwardBlock) -> list[FusionResult]:
        """Add a block; return the results that can be emitted now: in batches of at least
        ``max(lag, EMIT_MIN)`` samples, so that the backward pass does not cover the held-back
        ``lag`` samples too often."""
        self.blocks.append((chunk, block))
        if self.lag is None:
            return []
        held = sum(len(c) for c, _ in self.blocks)
        if held < self.lag + max(self.lag, EMIT_MIN):
            return []
        emit = 0
        while emit < len(self.blocks) - 1 and held - len(self.blocks[emit][0]) >= self.lag:
            held -= len(self.blocks[emit][0])
            emit += 1
        if emit == 0:
            return []
        results = self._smooth(emit)
        self.blocks = self.blocks[emit:]
        return results

    def flush(self) -> list[FusionResult]:
        """Smooth and emit everything held (the end of the data)."""
        if not self.blocks:
            return []
        results = self._smooth(len(self.blocks))
        self.blocks = []
        return results

    def _smooth(self, emit: int) -> list[FusionResult]:
        """Backward pass over every held block (newest first, one block's arrays at a time);
        results for the oldest ``emit`` blocks."""
        sl = self.model.linear.slices
        n = self.model.linear.n
        results: list[FusionResult] = []
        x_p_next = x_s_next = P_next = nxt = None
        for index in range(len(self.blocks) - 1, -1, -1):
            chunk, blk = self.blocks[index]
            x_f, x_p = blk.x_f, blk.x_p
            L = len(x_f)
            x_s, cov_dv, var_b = np.empty_like(x_f), np.empty((L, 3, 3)), np.empty((L, n))
            for seg in reversed(blk.segments):
                a, z = seg.start - blk.start, seg.stop - blk.start
                top = z - 1
                if nxt is None:  # the newest sample: smoothed = filtered (end of data or fixed-lag truncation)
                    P_s = seg.last_posterior()
                    x_s[top] = x_f[top]
                else:
                    P_f_top = seg.last_posterior()
                    if nxt.P_f is not None:
                        P_p_next, Phi_next = nxt.P_p[0], nxt.Phi[0]
                    else:
                        Phi_next = self.forward.disc.Phi
                        P_p_next = Phi_next @ P_f_top @ Phi_next.T + nxt.level.Q
                    x_s[top], P_s = rts_step(x_f[top], P_f_top, x_p_next, P_p_next, x_s_next, P_next, Phi_next)
                cov_dv[top], var_b[top] = P_s[sl["dv"], sl["dv"]], np.diag(P_s)
                top -= 1
                if seg.P_f is not None:
                    for k in range(top, a - 1, -1):
                        r = k - a
                        x_s[k], P_s = rts_step(x_f[k], seg.P_f[r], x_p[k + 1], seg.P_p[r + 1], x_s[k + 1], P_s,
                                               seg.Phi[r + 1])
                        cov_dv[k], var_b[k] = P_s[sl["dv"], sl["dv"]], np.diag(P_s)
                elif top >= a:
                    P_s = self._steady_back(seg, a, top, x_f, x_p, x_s, cov_dv, var_b, P_s)
                x_p_next, x_s_next, P_next, nxt = x_p[a], x_s[a], P_s, seg
            if index < emit:
                results.append(make_result(self.model, chunk, blk, x_s, cov_dv, var_b[:, sl["bg"]],
                                           var_b[:, sl["ba"]], smoothed=True))
        return results[::-1]

    def _steady_back(self, seg: Segment, a: int, top: int, x_f, x_p, x_s, cov_dv, var_b, P_s) -> np.ndarray:
        """Steady-gain backward pass over rows ``a … top`` of a block (the row after them, the
        segment's last, done: smoothed covariance ``P_s``); returns the smoothed covariance at row ``a``.

        Covariance in the two-filter form ``P = (P_f⁻¹ + I_b)⁻¹``: the backward information ``I_b``
        (future data only) follows the steady backward recursion — taken at the last row as
        ``P_s⁻¹ − P_f⁻¹`` and carried back as the no-excess smoother ``P_ns = (P_post⁻¹ + I_b)⁻¹``,
        ``P_ns − P_smooth`` decaying as ``C^j (·) C^jᵀ`` — and the forward covariance is
        ``P_post + E`` where the filter still carries an excess ``E`` (weakly observable states
        after a start), else ``P_post`` (then ``P = P_ns``).
        """
        sl = self.model.linear.slices
        sm, ss = seg.level.smoother, seg.level.ss
        x_s[a:top + 1] = sm.backward(x_f[a:top + 1], x_p[a + 1:top + 2], x_s[top + 1])
        L = top + 1 - a
        info_post = np.linalg.inv(ss.P_post)
        excess = seg.excess_grid()
        if excess is None:
            P_ns_last = P_s
        else:
            I_b = np.linalg.inv(P_s) - np.linalg.inv(seg.last_posterior())
            w, V = np.linalg.eigh(0.5 * (I_b + I_b.T))
            P_ns_last = np.linalg.inv(info_post + (V * np.maximum(w, 0.0)) @ V.T)
        rows, dev = sm.deviation_grid(P_ns_last, L)          # rows counted back from ``top``
        P_ns = sm.P_smooth + dev
        if excess is None:
            cov, var = grid_parts(rows, P_ns, L, sl["dv"])
            cov_dv[a:top + 1], var_b[a:top + 1] = cov[::-1], var[::-1]
            B = np.linalg.matrix_power(sm.C, L)
            return sm.P_smooth + B @ (P_ns_last - sm.P_smooth) @ B.T
        e_rows, e_mats = excess                             # rows counted forward from ``a``
        want = np.unique(np.concatenate([L - 1 - rows, e_rows]))
        fwd = _resample(e_rows, e_mats, want)
        back = _resample(L - 1 - rows[::-1], P_ns[::-1], want)
        mats = np.linalg.inv(np.linalg.inv(ss.P_post + fwd) + np.linalg.inv(back) - info_post)
        cov, var = grid_parts(want, mats, L, sl["dv"])
        cov_dv[a:top + 1], var_b[a:top + 1] = cov, var
        return mats[0]


def _resample(rows: np.ndarray, mats: np.ndarray, want: np.ndarray) -> np.ndarray:
    """Matrices (J, n, n) given at increasing ``rows``, linearly interpolated to ``want`` (K,)."""
    if len(rows) == 1:
        return np.broadcast_to(mats[0], (len(want),) + mats.shape[1:]).copy()
    flat = mats.reshape(len(rows), -1)
    hi = np.clip(np.searchsorted(rows, want, side="right"), 1, len(rows) - 1)
    lo = hi - 1
    frac = ((want - rows[lo]) / np.maximum(rows[hi] - rows[lo], 1))[:, None]
    return (flat[lo] * (1.0 - frac) + flat[hi] * frac).reshape((len(want),) + mats.shape[1:])


def _jitter_cov(jitter: np.ndarray) -> np.ndarray:
    """Diagonal covariances (L, 3, 3) of the unresolved motion (L, 3)."""
    out = np.zeros((len(jitter), 3, 3))
    out[:, [0, 1, 2], [0, 1, 2]] = jitter
    return out


def forward_covariances(model, block: ForwardBlock) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward Δv covariances (L, 3, 3) (with the unresolved motion) and bias variances (L, 3),
    (L, 3) of a block."""
    sl = model.linear.slices
    L = len(block.x_f)
    cov_dv = np.empty((L, 3, 3))
    var_b = np.empty((L, model.linear.n))
    for seg in block.segments:
        a, z = seg.start - block.start, seg.stop - block.start
        if seg.P_f is not None:
            cov_dv[a:z] = seg.P_f[:, sl["dv"], sl["dv"]]
            var_b[a:z] = np.diagonal(seg.P_f, axis1=1, axis2=2)
        else:
            cov_dv[a:z] = seg.level.ss.P_post[sl["dv"], sl["dv"]]
            var_b[a:z] = np.diag(seg.level.ss.P_post)
            excess = seg.excess_grid()
            if excess is not None:
                ex_cov, ex_var = grid_parts(*excess, z - a, sl["dv"])
                cov_dv[a:z] += ex_cov
                var_b[a:z] += ex_var
    return cov_dv + _jitter_cov(block.jitter), var_b[:, sl["bg"]], var_b[:, sl["ba"]]


def forward_block(model, block: ForwardBlock, name: str) -> np.ndarray:
    """Forward covariance block (L, 3, 3) of the three states ``name`` (a model slice) of a block."""
    sl = model.linear.slices[name]
    out = np.empty((len(block.x_f), 3, 3))
    for seg in block.segments:
        a, z = seg.start - block.start, seg.stop - block.start
        if seg.P_f is not None:
            out[a:z] = seg.P_f[:, sl, sl]
        else:
            out[a:z] = seg.level.ss.P_post[sl, sl]
            excess = seg.excess_grid()
            if excess is not None:
                out[a:z] += grid_parts(*excess, z - a, sl)[0]
    return out


def linearisation_cov(model, chunk: FusionInputs, block: ForwardBlock) -> np.ndarray | None:
    """Δv covariance (L, 3, 3) the model's linearisation error adds (``model.linearisation_cov``,
    given the covariance of the linearisation point: the forward estimate's, or the prior's when
    the chunk was linearised at zero), or None for a model without one."""
    extra = getattr(model, "linearisation_cov", None)
    if extra is None:
        return None
    name = model.linearisation_states
    if block.linearised:
        return extra(chunk, forward_block(model, block, name))
    sl = model.linear.slices[name]
    return extra(chunk, model.linear.P0[sl, sl])


def make_result(model, chunk: FusionInputs, block: ForwardBlock, x: np.ndarray | None = None,
                cov_dv: np.ndarray | None = None, var_bg: np.ndarray | None = None, var_ba: np.ndarray | None = None,
                smoothed: bool = False) -> FusionResult:
    """A :class:`FusionResult` of a block: forward only, or smoothed states with the forward kept aside;
    the Δv covariances with the model's linearisation error (:func:`linearisation_cov`) added."""
    f_cov, f_bg, f_ba = forward_covariances(model, block)
    lin_cov = linearisation_cov(model, chunk, block)
    if lin_cov is not None:
        f_cov = f_cov + lin_cov
        if smoothed:
            cov_dv = cov_dv + lin_cov
    if not smoothed:
        x, cov_dv, var_bg, var_ba = block.x_f, f_cov, f_bg, f_ba
    else:
        cov_dv = cov_dv + _jitter_cov(block.jitter)
    cols = compute_outputs(model, chunk, x, cov_dv, var_bg, var_ba)
    extra = {}
    if smoothed:
        extra = {"dv_b_forward_mps": block.x_f[:, model.linear.slices["dv"]].copy(),
                 "sigma_dv_b_forward_mps": np.sqrt(np.diagonal(f_cov, axis1=1, axis2=2)),
                 "cov_dv_b_forward": f_cov}
    return FusionResult(model=model.name, smoothed=smoothed, t_s=chunk.t_s.copy(), nis=block.nis,
                        alpha=block.alpha, beta=block.beta, events=list(block.events), **cols, **extra)


class Pipeline:
    """Chunks in, results out: ``iterations`` forward passes (each linearised at the previous
    one's estimate), then the smoother (``smooth``; ``lag`` samples for a fixed-lag smoother,
    None for exact RTS at the end of the data) — module docstring."""

    def __init__(self, model, *, smooth: bool = True, iterations: int = 1, lag: int | None = None,
                 options: EngineOptions | None = None):
        if iterations < 1:
            raise ValueError(f"iterations must be ≥ 1, got {iterations}")
        self.model = model
        levels: dict[tuple[int, ...], Level] = {}
        self.passes = [ForwardFilter(model, options, levels) for _ in range(iterations)]
        self.smoother = Smoother(model, self.passes[-1], lag, options) if smooth else None

    def push(self, chunk: FusionInputs) -> list[FusionResult]:
        """Process one chunk; return whatever results are ready."""
        x_lin = None
        prepared = self.model.prepare(chunk)
        for forward in self.passes[:-1]:
            x_lin = forward.process(chunk, x_lin, prepared).x_f
        block = self.passes[-1].process(chunk, x_lin, prepared)
        if self.smoother is None:
            return [make_result(self.model, chunk, block)]
        return self.smoother.push(chunk, block)

    def flush(self) -> list[FusionResult]:
        """End of data: the results still held."""
        return [] if self.smoother is None else self.smoother.flush()
