"""The residual model that knows the pole: spectral whitening of the rate residuals (DESIGN.md §5.9).

Why. Over PHINS interval ``k`` the GX3 turns with the pole, so its mean rate carries, besides the
mount, bias and noise of :mod:`calib.fine_align_model`, the flex term

    e_k = R_bμ (φ(t_k+1) − φ(t_k)) / T_k,

``φ`` the pole's tilt (b): bounded and stationary, so ``e`` telescopes — its covariance
``C_e(j) = (2γ(j) − γ(j−1) − γ(j+1))/T²`` (``γ`` the tilt's autocovariance) has the spectrum
``S_e(f) = 4 sin²(πfT)/T² · S_φ(f)``, which *vanishes* at low frequency and peaks at the pole's
modes. The PHINS attitude noise differenced into rates does the same; the GX3 white noise
(``N²`` per Hz) is flat, the bias wander red. A white residual model spreads the variance of
the 1–5 Hz flex over every frequency, so it overstates the σ of a mount that the slow vehicle
motion pins at low frequency, where the flex adds nothing, and it weights the intervals wrongly.

Model. The residual sequence ``r_k`` (K, 3), μ, of the intervals on their regular PHINS grid is a
stationary Gaussian process with a 3 × 3 spectral matrix ``S(f)`` — whatever the pole's modes,
spectrum, torsion or axis couplings; ``S`` is *measured*, not assumed: the smoothed
cross-periodogram of the residuals of a first fit (:meth:`ResidualWhitener.fit`; a Daniell kernel of
at least ``bandwidth_hz`` and :data:`RELATIVE_BANDWIDTH` of the frequency, so the spectrum of the
GX3-minus-PHINS relative rate shows the pole's modes).

Estimator and bound. For a regression ``r = J x + ε`` in such noise the Fisher information is,
asymptotically (Whittle 1953; Brillinger, *Time Series*, 1981, §8.2),

    I = Σ_f J̃(f)ᴴ S(f)⁻¹ J̃(f)        (J̃ the DFT of the Jacobian columns),

the Cramér–Rao bound is ``I⁻¹``, and generalised least squares on residuals *whitened* by
``W(f) = L(f)⁻¹`` (``S = L Lᴴ``, Cholesky) attains it: ``‖W r‖² = rᴴ S⁻¹ r`` (the circulant
approximation of the Toeplitz covariance, exact up to end effects of the order of the
whitening filter's length over the record's). The pole's vibration then costs almost nothing:
the mount, the bias and the time model are told by the vehicle's slow motion, where ``S`` is the
GX3 noise alone. Near-singular ``S`` at DC (the telescoping) is not a problem here, because the
GX3 white noise floors it; a ridge of :data:`RIDGE` × the mean power keeps every inverse finite.

Slow noise. Below the pole's modes the tilt's spectrum is flat (a mode well above its frequency
responds quasi-statically), so the flex share of ``S`` goes as ``sin²(πfT)``, and so does the
differenced PHINS attitude noise: at low frequency the residual is the GX3 white noise — the floor
the bias and the mount are told against — plus a rising ``s = sin²(πfT)`` part. Below the top of
:func:`low_band` (the frequency where ``tr S`` has risen :data:`LOW_FIT_LEVEL`-fold above its level
at :data:`LOW_CUTOFF_HZ`, and at least twice the band of the vehicle's motion,
:func:`motion_band_hz`), ``S`` is therefore the fit ``A + B s + C s²`` to the raw cross-periodogram
over ``[LOW_CUTOFF_HZ, top]`` (:func:`_low_model`; ``C`` takes the rise of a mode's response as it
is approached). ``S(0) = A`` is the white floor — never below the GX3's own white noise in any direction of
the μ axes (``floor``, :func:`gx3_white_floor`, read from the top of the GX3's band; :func:`_at_least`):
where the flex already rises steeply at the cutoff, the extrapolation can fall short of it (a quarter, on
one broadly damped pole). A spectrum held flat at its level above the motion band (as before) carries there
the flex of that band, down to DC: on a broadly damped pole 5 × the GX3 noise in amplitude, so the bias 1σ
came out 2–4 × too large and the mount's too large where the vehicle moves slowest (bench/RESULTS.md,
flexing dives). ``B`` itself is the tilt's power below the pole's modes, ``S_φ(0) = B T²/4``
(:func:`tilt_power_from_rise`), which the covariance needs for the tilt's other way into the rates, as a
wandering mount (:mod:`calib.fine_align_tilt`). The smoothed periodogram itself is not used there: its
kernel carries the ``f²`` rise of the neighbouring bins into the low ones (the same excess at DC), and with
few degrees of freedom per bin it would weight the motion band by chance. Below the cutoff lie the DC bin
(the fitted bias) and the bias wander, which the fit does not see: with the configured densities
(``wander``) their spectrum (:func:`wander_power`) is added to ``S`` at every frequency but DC — GLS on the
whole noise: the slowest turns, where a wander of 18°/h outweighs the GX3 white noise below ≈ 0.01 Hz, count
less, the faster motion more (10-minute flexing dives: the mount's RMS error −20 % on a broadly damped pole,
bench/RESULTS.md). The wander's share of the *covariance* still comes from the configured densities through
the estimator's exact influence (:mod:`calib.fine_align_wander`); the Newey–West term of the sandwich,
seconds long, does not see it, so it is not counted twice. DC keeps the white floor: the bias is the
window's mean, which the wander's DC is part of. The fit has absorbed the noise along its 9 regressors in
the motion band, a few of its hundreds of degrees of freedom there: the periodogram of the fitted residuals
is that of the true ones within a few per cent (measured on the truth simulator's dives).

Gaps. Intervals dropped from the regular grid (a gap, a hand rotation on deck) are zeros in
both residual and Jacobian: the estimator stays consistent; the covariance is the sandwich of
the whitened scores (:func:`calib.fine_align._sandwich_covariance`), which does not rely on ``S``
being exact.
"""

from __future__ import annotations

import numpy as np
from scipy import fft as sfft

__all__ = ["BANDWIDTH_HZ", "FLEX_LEVEL", "LOW_CUTOFF_HZ", "LOW_FIT_LEVEL", "LOW_FIT_TOP_HZ", "LOW_FLOOR_SHARE",
           "MIN_BINS", "RELATIVE_BANDWIDTH", "RIDGE", "MOTION_SHARE", "ResidualWhitener", "band_noise", "clipped",
           "flex_band", "low_band", "motion_band_hz", "regular_slots", "tilt_power_from_rise", "wander_power",
           "gx3_white_floor"]

BANDWIDTH_HZ = 0.1
"""Least width of the Daniell kernel smoothing the cross-periodogram (Hz): 2·60 degrees of freedom
per bin on a 10-minute dive (an estimated spectrum with few degrees of freedom would weight down
the frequencies where the noise happened to be large, and the σ would come out low)."""
RELATIVE_BANDWIDTH = 0.2
"""… and at least this fraction of the frequency (±10 %): the pole's modes are resolved to their own
width (a mode of ζ = 0.05 spans ±5 %), where the regressors, the vehicle's motion, have no power."""
MIN_BINS = 15
"""Fewest periodogram bins the kernel averages (short records: a wider band, a steadier estimate)."""
RIDGE = 1e-6
"""Ridge added to S(f), relative to its mean power: keeps the inverse finite on a silent axis."""
LOW_CUTOFF_HZ = 0.05
"""The low band's fit starts at this frequency (Hz; below it: the DC bin and the bias wander; module notes,
"Slow noise")."""


def regular_slots(t_start, t_end) -> tuple[np.ndarray, float]:
    """Slot index (K,) of each interval on the regular grid of the median interval, and that step (s)."""
    t_start = np.asarray(t_start, dtype=float)
    step = float(np.median(np.asarray(t_end, dtype=float) - t_start))
    slots = np.rint((t_start - t_start[0]) / step).astype(np.int64)
    if np.any(np.diff(slots) < 1):  # irregular epochs: fall back to consecutive slots
        slots = np.arange(t_start.size, dtype=np.int64)
    return slots, step


FFT_WORKERS = 2
"""Threads of each FFT (scipy.fft ``workers``)."""


def _times(M: np.ndarray, spec: np.ndarray) -> np.ndarray:
    """``M(f) x(f)`` per bin: M (F, 3, 3), spec (..., F, 3) → (..., F, 3)."""
    return spec[..., 0, None] * M[:, :, 0] + spec[..., 1, None] * M[:, :, 1] + spec[..., 2, None] * M[:, :, 2]


def _daniell(P: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Moving average of (F, 3, 3) over 2·half[i] + 1 bins around bin i, extended by Hermitian
    symmetry at both ends."""
    n = P.shape[0]
    half = np.clip(np.asarray(half, dtype=np.int64), 0, max(n - 2, 0))
    h = int(half.max()) if half.size else 0
    if h <= 0:
        return P.copy()
    ext = np.concatenate([np.conj(P[1:h + 1][::-1]), P, np.conj(P[-h - 1:-1][::-1])])
    c = np.concatenate([np.zeros((1,) + P.shape[1:], dtype=complex), np.cumsum(ext, axis=0)])
    centre = np.arange(n) + h
    return (c[centre + half + 1] - c[centre - half]) / (2 * half + 1)[:, None, None]


LOW_FIT_LEVEL = 10.0
"""The low band's fit (:func:`low_band`) reaches up to where ``tr S`` first exceeds this × its level at
:data:`LOW_CUTOFF_HZ` (the flex has risen 10 dB above the floor there: further up its tilt spectrum need not
be flat) …"""
LOW_FIT_TOP_HZ = 1.0
"""… and no further than this (Hz), but at least to twice the band of the vehicle's motion."""
LOW_FLOOR_SHARE = 0.1
"""Least eigenvalue of the low band's model, relative to the smallest of ``S`` at :data:`LOW_CUTOFF_HZ`: a fit
that extrapolates the white floor to nothing must not make the estimate look exact."""


def low_band(f: np.ndarray, S: np.ndarray, motion_hz: float, step_s: float) -> tuple[int, int] | None:
    """Bins ``[start, stop)`` of the low band's fit (module notes, "Slow noise"), or None when the record
    is too short for it (fewer than 3 × :data:`MIN_BINS` bins).

    ``start``: the first bin at :data:`LOW_CUTOFF_HZ`; ``stop``: where ``tr S`` (smoothed) first exceeds
    :data:`LOW_FIT_LEVEL` × its level at the cutoff, at least ``2 motion_hz``, at most
    :data:`LOW_FIT_TOP_HZ` and half the grid's Nyquist frequency.
    """
    start = int(np.searchsorted(f, LOW_CUTOFF_HZ))
    power = np.trace(S, axis1=1, axis2=2).real
    if start >= f.size:
        return None
    rise = np.flatnonzero(power[start:] > LOW_FIT_LEVEL * power[start])
    top = f[start + rise[0]] if rise.size else f[-1]
    top = min(max(top, 2.0 * motion_hz), LOW_FIT_TOP_HZ, 0.25 / step_s)
    stop = int(np.searchsorted(f, top))
    return (start, stop) if stop - start >= 3 * MIN_BINS else None


def _low_model(f: np.ndarray, P: np.ndarray, S: np.ndarray, band: tuple[int, int],
               step_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``S(f) = A + B s + C s²``, ``s = sin²(πfT)``, on bins ``[0, stop)``: (stop, 3, 3) (module notes, "Slow noise"),
    and ``B`` (3, 3), the quasi-static tilt's share (:func:`_held_psd` of its real part).

    A, B, C (3 × 3 Hermitian) by least squares on the raw cross-periodogram ``P`` over the fit band, each
    bin weighted by ``1/(tr S)²`` (a periodogram's variance is its power squared); every matrix's
    eigenvalues are then held at or above :data:`LOW_FLOOR_SHARE` × the smallest of ``S`` at the cutoff.
    """
    start, stop = band
    s = np.sin(np.pi * f * step_s) ** 2
    X = np.stack([np.ones(stop - start), s[start:stop], s[start:stop] ** 2], axis=1)
    w = 1.0 / np.maximum(np.trace(S[start:stop], axis1=1, axis2=2).real, 1e-300)
    coef = np.linalg.lstsq(X * w[:, None], P[start:stop].reshape(stop - start, 9) * w[:, None], rcond=None)[0]
    X_all = np.stack([np.ones(stop), s[:stop], s[:stop] ** 2], axis=1)
    model = (X_all @ coef).reshape(stop, 3, 3)
    model = 0.5 * (model + np.conj(np.swapaxes(model, 1, 2)))
    floor = LOW_FLOOR_SHARE * float(np.linalg.eigvalsh(S[start]).min())
    return _clamped(model, floor), _held_psd(coef[1].reshape(3, 3).real)


def _clamped(M: np.ndarray, low: float) -> np.ndarray:
    """Hermitian matrices M (..., 3, 3) with their eigenvalues held at ``low`` or above."""
    lam, V = np.linalg.eigh(M)
    return (V * np.maximum(lam, low)[..., None, :]) @ np.conj(np.swapaxes(V, -1, -2))


def _at_least(S: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """``S`` (F, 3, 3) raised to ``S ⪰ diag(floor)`` in every direction, not only on the diagonal.

    The GX3's white noise is in every residual, independently per μ axis, so no combination of the axes
    can be quieter than it: ``F^{-1/2} S F^{-1/2}`` has its eigenvalues held at 1 or above (``F = diag(floor)``).
    Held on the diagonal alone, a fit that extrapolates the pole's flex (a rank-2 process, perpendicular to the
    pole) below the cutoff can leave some off-axis combination of the axes below the GX3's noise; generalised
    least squares then leans on that combination and its 1σ comes out low (×1.5 for the roll mount on a broadly
    damped pole).
    """
    root = np.sqrt(np.maximum(floor, 1e-300))
    return _clamped(S / root[:, None] / root[None, :], 1.0) * root[:, None] * root[None, :]


def _held_psd(M: np.ndarray) -> np.ndarray:
    """The symmetric part of a real (3, 3) matrix with its negative eigenvalues set to zero."""
    return _clamped(0.5 * (M + M.T), 0.0)


def tilt_power_from_rise(rise: np.ndarray, step_s: float) -> np.ndarray:
    """The pole tilt's low-frequency power ``S_φ(0)`` (3, 3), μ, rad² per grid step, from the rise ``B``
    of ``S = A + B s + …`` (module notes, "Slow noise"; :mod:`calib.fine_align_tilt`).

    The telescoped tilt adds ``4 sin²(πfT)/T² · S_φ(f)`` to the residual's spectrum; below the pole's
    modes ``S_φ`` is flat (a mode well above the frequency responds quasi-statically), so
    ``B = 4 S_φ(0)/T²``. The differenced PHINS attitude noise rises the same way and is counted as tilt:
    a bound, far below the pole's on a flexing dive.
    """
    return np.asarray(rise, dtype=float) * step_s**2 / 4.0


class ResidualWhitener:
    """The whitening ``W(f)`` of the residuals on their regular grid (module notes).

    slots : (K,) grid index of each interval in use; n : FFT length (≥ the grid's span);
    W : (n//2 + 1, 3, 3) whitening matrices, ``Wᴴ W = S⁻¹``; S : the spectral matrices
    ((rad/s)² per grid step, i.e. the variance a white sequence would have per interval);
    step_s : grid step (s); bandwidth_hz : the smoothing kernel's width.
    """

    def __init__(self, slots: np.ndarray, n: int, S: np.ndarray, step_s: float, bandwidth_hz: float = BANDWIDTH_HZ,
                 tilt_power: np.ndarray | None = None):
        self.slots, self.n, self.S, self.step_s = slots, int(n), S, float(step_s)
        self.bandwidth_hz = float(bandwidth_hz)
        self.tilt_power = np.zeros((3, 3)) if tilt_power is None else np.asarray(tilt_power, dtype=float)
        L = np.linalg.cholesky(S)
        self.W = np.linalg.inv(L)

    @classmethod
    def fit(cls, t_start, t_end, residuals, bandwidth_hz: float = BANDWIDTH_HZ,
            hold_below_hz: float = LOW_CUTOFF_HZ, wander=None, floor=None) -> ResidualWhitener:
        """Estimate ``S(f)`` from residuals (K, 3) rad/s, μ, of intervals [t_start, t_end] (K,) s;
        ``wander`` (:class:`calib.fine_align_wander.BiasWander` or None): its spectrum added but at DC;
        ``floor`` (3,) or None: least power of each μ axis (:func:`gx3_white_floor`).

        Below the top of :func:`low_band` (at least ``2 hold_below_hz``, the band of the vehicle's
        motion, :func:`motion_band_hz` of the regressors) ``S`` is the white floor plus its rise,
        ``A + B s + C s²`` (module notes, "Slow noise"); on a record too short for that fit it is
        held below :data:`LOW_CUTOFF_HZ` at its mean over ``[f_c, 2 f_c]``.
        """
        slots, step = regular_slots(t_start, t_end)
        r = np.asarray(residuals, dtype=float)
        n = sfft.next_fast_len(int(slots[-1]) + 1, real=True)
        grid = np.zeros((n, 3))
        grid[slots] = r - r.mean(axis=0)
        spec = sfft.rfft(grid, axis=0)
        P = spec[:, :, None] * np.conj(spec[:, None, :]) / max(r.shape[0], 1)
        if P.shape[0] > 1:
            P[0] = P[1].real  # the DC bin holds the fitted bias, not the noise: take its neighbour's power
        bins = np.arange(P.shape[0])
        half = np.maximum(max(int(round(0.5 * bandwidth_hz * n * step)), (MIN_BINS - 1) // 2),
                          np.rint(0.5 * RELATIVE_BANDWIDTH * bins).astype(np.int64))
        S = _daniell(P, half)
        f = sfft.rfftfreq(n, step)
        band = low_band(f, S, hold_below_hz, step)
        rise = np.zeros((3, 3))
        if band is not None:
            S[:band[1]], rise = _low_model(f, P, S, band, step)
        elif f[-1] > LOW_CUTOFF_HZ:  # a short record: S held below the cutoff at its level just above
            above = np.flatnonzero(f >= LOW_CUTOFF_HZ)  # its bins up to twice the cutoff, at least the first
            upto = max(int(np.searchsorted(f, 2.0 * LOW_CUTOFF_HZ, side="right")), above[0] + 1)
            held = S[above[0]:upto].mean(axis=0).real
            S[f < LOW_CUTOFF_HZ] = held
            if floor is not None:  # all of the power above the GX3's own at the cutoff counted as tilt: a bound
                excess = held - np.diag(np.minimum(np.asarray(floor, dtype=float), np.diag(held)))
                rise = _held_psd(excess) / np.sin(np.pi * f[above[0]] * step) ** 2
        if floor is not None:
            S = _at_least(S, np.asarray(floor, dtype=float))
        if wander is not None:
            S[1:] += wander_power(wander, f[1:], step)[:, None, None] * np.eye(3)
        S[0] = S[0].real
        if n % 2 == 0:
            S[-1] = S[-1].real
        S = 0.5 * (S + np.conj(np.swapaxes(S, 1, 2)))
        power = float(np.mean(np.trace(S, axis1=1, axis2=2).real)) / 3.0
        S = S + (RIDGE * max(power, 1e-300)) * np.eye(3)
        return cls(slots, n, S, step, bandwidth_hz, tilt_power_from_rise(rise, step))

    @property
    def frequencies_hz(self) -> np.ndarray:
        """Frequency (F,) Hz of each spectral bin."""
        return sfft.rfftfreq(self.n, self.step_s)

    def _grid(self, x: np.ndarray) -> np.ndarray:
        grid = np.zeros(x.shape[:-2] + (self.n, 3))
        grid[..., self.slots, :] = x
        return grid

    def apply(self, x) -> np.ndarray:
        """Whitened ``W x``: (..., n, 3) of interval series x (..., K, 3)."""
        spec = sfft.rfft(self._grid(np.asarray(x, dtype=float)), axis=-2, workers=FFT_WORKERS)
        return sfft.irfft(_times(self.W, spec), n=self.n, axis=-2, workers=FFT_WORKERS)

    def adjoint(self, y) -> np.ndarray:
        """``Wᵀ y`` at the intervals in use: (..., K, 3) of whitened series y (..., n, 3)."""
        spec = sfft.rfft(np.asarray(y, dtype=float), axis=-2, workers=FFT_WORKERS)
        W_h = np.conj(np.swapaxes(self.W, 1, 2))
        out = sfft.irfft(_times(W_h, spec), n=self.n, axis=-2, workers=FFT_WORKERS)
        return out[..., self.slots, :]

    def inverse_apply(self, x) -> np.ndarray:
        """``S⁻¹ x`` = ``Wᵀ W x`` at the intervals in use (..., K, 3)."""
        return self.adjoint(self.apply(x))


def wander_power(wander, f_hz: np.ndarray, step_s: float) -> np.ndarray:
    """The configured bias wander's power (F,) in ``S``'s units ((rad/s)² per grid step) at ``f_hz`` > 0.

    Its two-sided density (:meth:`calib.fine_align_wander.BiasWander.power`: rate random walk plus the
    bias instability, Gauss–Markov with the configured correlation time or else the flicker bound) over the
    step ``T``. ``wander``: a :class:`calib.fine_align_wander.BiasWander`.
    """
    return wander.power(f_hz) / step_s


WHITE_BAND = 0.7
""":func:`gx3_white_floor` reads the GX3's own spectrum above this fraction of its Nyquist frequency."""


def gx3_white_floor(integral, t_start, t_end) -> np.ndarray:
    """The GX3 white noise's share of ``S`` (3,) per μ axis ((rad/s)² per interval): a floor under the residual's.

    The GX3's own rates well above the vehicle's motion and the pole's modes (the top of its band,
    :data:`WHITE_BAND` of Nyquist: 35–50 Hz at 100 Hz) are its white noise alone; their robust variance
    (1.4826 × MAD: sparse spikes stay out), over the band's share of the spectrum, gives the per-sample
    one, and the interval means over ``[t_start, t_end]`` (K,) s, GX3 time, of a unit
    white sequence on the same samples (seeded) the factor to the interval mean's. The residual's spectrum
    cannot lie below it at any frequency (module notes, "Slow noise": a low band fitted to a strongly
    rising flex must not extrapolate the floor away). An internal low-pass of the sensor only lowers it.
    integral : :class:`calib.rates.RateIntegral` of the GX3 run.
    """
    from calib.rates import RateIntegral

    w = integral.omega - integral.omega.mean(axis=0)
    top = sfft.rfftfreq(w.shape[0]) >= 0.5 * WHITE_BAND
    spec = sfft.rfft(w, axis=0, workers=FFT_WORKERS)
    high = sfft.irfft(spec * top[:, None], n=w.shape[0], axis=0, workers=FFT_WORKERS)
    robust = 1.4826 * np.median(np.abs(high - np.median(high, axis=0)), axis=0)  # spikes are sparse
    sample_var = robust**2 / top.mean()
    unit = np.random.default_rng(0).standard_normal((w.shape[0], 1)) * np.ones(3)
    means = RateIntegral(integral.t + integral.origin, unit).mean(t_start, t_end)[:, 0]
    return sample_var * float(np.mean(means**2))


MOTION_SHARE = 0.9
""":func:`motion_band_hz`: the band holding this share of the regressors' power."""


def motion_band_hz(t_start, t_end, regressors) -> float:
    """Frequency (Hz) below which :data:`MOTION_SHARE` of the power of ``regressors`` (K, m) lies
    (centred; on the intervals' regular grid) — the band of the vehicle's motion."""
    slots, step = regular_slots(t_start, t_end)
    reg = np.asarray(regressors, dtype=float)
    n = sfft.next_fast_len(int(slots[-1]) + 1, real=True)
    grid = np.zeros((n, reg.shape[1]))
    grid[slots] = reg - reg.mean(axis=0)
    power = np.sum(np.abs(sfft.rfft(grid, axis=0)) ** 2, axis=1)
    power[0] = 0.0
    total = np.cumsum(power)
    if not total[-1] > 0.0:
        return LOW_CUTOFF_HZ
    return float(sfft.rfftfreq(n, step)[np.searchsorted(total, MOTION_SHARE * total[-1])])


def clipped(residuals, scale: float) -> np.ndarray:
    """Residuals (K, 3) clipped per axis at ``scale`` × their robust σ (1.4826 × median |r|): a spike or a
    stretch of hand rotation must not colour the spectrum the fit is weighted by."""
    r = np.asarray(residuals, dtype=float)
    bound = scale * np.maximum(1.4826 * np.median(np.abs(r - np.median(r, axis=0)), axis=0), 1e-300)
    return np.clip(r, np.median(r, axis=0) - bound, np.median(r, axis=0) + bound)


def band_noise(t_start, t_end, residuals, regressors) -> np.ndarray:
    """Residual noise (3,) rad/s per μ axis in the band where ``regressors`` have their power.

    ``σ_a² = Σ_f S_aa(f) w(f) / Σ_f w(f)``, ``w = Σ_i |DFT(regressor_i − mean)|²``: for a
    regressor that varies slowly against the noise's correlation this is the white-noise level
    that gives an unweighted fit the variance it really has (for the mount, the centred body
    rates ``ω_b``; :func:`calib.excitation.measure_excitation` then predicts an honest σ).
    residuals, regressors : (K, 3) on the intervals [t_start, t_end] (K,) s.
    """
    whitener = ResidualWhitener.fit(t_start, t_end, residuals)
    reg = np.asarray(regressors, dtype=float)
    grid = np.zeros((whitener.n, reg.shape[1]))
    grid[whitener.slots] = reg - reg.mean(axis=0)
    weight = np.sum(np.abs(sfft.rfft(grid, axis=0)) ** 2, axis=1)
    weight[0] = 0.0
    total = weight.sum()
    if not total > 0.0:
        return np.sqrt(np.mean(np.diagonal(whitener.S, axis1=1, axis2=2).real, axis=0))
    return np.sqrt(np.einsum("f,fa->a", weight, np.diagonal(whitener.S, axis1=1, axis2=2).real) / total)


FLEX_LEVEL = 2.0
"""A frequency belongs to the flex band where the residual power exceeds this × its low-frequency level …"""
FLEX_PEAK_SHARE = 0.01
"""… and this share of its peak (20 dB down): the differenced PHINS attitude noise, which also rises with
frequency, stays out of the band."""


def flex_band(whitener: ResidualWhitener) -> dict | None:
    """The pole's modes as the residual spectrum shows them, or None when nothing rises above the floor.

    The floor is the total power ``tr S`` at :data:`LOW_CUTOFF_HZ` (the GX3 noise); the band spans
    the frequencies where ``tr S`` exceeds :data:`FLEX_LEVEL` × the floor and :data:`FLEX_PEAK_SHARE`
    × the peak. The tilt RMS inverts the
    telescoping (module notes): ``S_φ(f) = (tr S(f) − floor) T² / (4 sin²(πfT))`` summed over the band
    (frequencies as seen through the intervals: a mode above the PHINS Nyquist shows aliased).
    Returns ``{"low_hz", "high_hz", "peak_hz", "tilt_rms_rad", "floor_radps"}``.
    """
    f = whitener.frequencies_hz
    power = np.trace(whitener.S, axis1=1, axis2=2).real
    floor = float(power[np.searchsorted(f, LOW_CUTOFF_HZ)]) if f[-1] > LOW_CUTOFF_HZ else float(power[0])
    above = (power > FLEX_LEVEL * floor) & (f > LOW_CUTOFF_HZ)
    if not above.any():
        return None
    above &= power > FLEX_PEAK_SHARE * float(power[above].max())
    T = whitener.step_s
    excess = np.where(above, power - floor, 0.0)
    gain = 4.0 * np.sin(np.pi * f * T) ** 2 / T**2
    tilt_var = 2.0 / whitener.n * float(np.sum(excess[above] / np.maximum(gain[above], 1e-300)))
    return {"low_hz": float(f[above][0]), "high_hz": float(f[above][-1]), "peak_hz": float(f[np.argmax(excess)]),
            "tilt_rms_rad": float(np.sqrt(tilt_var)), "floor_radps": float(np.sqrt(floor / 3.0))}
