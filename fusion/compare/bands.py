"""Velocity errors by frequency band (DESIGN.md §5.10).

The PHINS is best at low frequency, the GX3 at high frequency, the pole's bending modes lie in
between: a motion estimate is judged in each band, not only in total. An error series ``e``
(N, 3) m/s on a uniform grid of step ``dt`` s is split by an FFT mask into the bands of
:data:`BANDS` (Hz, half-open ``[lo, hi)``; the DC bin belongs to the lowest band), and each
band's error is its 3-D RMS ``sqrt(mean |e_band|²)``; the bands' squares add up to the
total's (Parseval). ``minute`` is the 3-D RMS of the 60-s block means (what a 1-minute mean
current inherits from the head velocity). :func:`band_z` is the same split of a normalised
error (error over the reported 1σ per axis): its total RMS is 1 when the reported σ is honest, and
its split shows in which band the error the σ covers sits. :func:`oracle_error` bounds what blending
several estimates by frequency could reach: the best weights per narrow band, fitted to the truth.
"""

from __future__ import annotations

import numpy as np

from fusion.errors import FusionError

__all__ = ["BANDS", "BAND_NAMES", "band_errors", "band_z", "block_means", "oracle_error"]

BANDS = ((0.0, 0.1), (0.1, 1.0), (1.0, 10.0), (10.0, 50.0))
"""Frequency bands, Hz (DESIGN.md §5.10)."""
BAND_NAMES = ("<0.1 Hz", "0.1-1 Hz", "1-10 Hz", "10-50 Hz", "1-min", "total")
"""Keys of :func:`band_errors`: the four bands, the 1-minute means, the total."""
MINUTE_S = 60.0


def _uniform_step(t_s: np.ndarray) -> float:
    dt = np.diff(np.asarray(t_s, dtype=float))
    if len(dt) < 16:
        raise FusionError(f"band errors need at least 17 samples, got {len(dt) + 1}")
    step = float(np.median(dt))
    if np.max(np.abs(dt - step)) > 0.25 * step:
        raise FusionError("band errors need uniformly sampled data (a gap or jump in t_s)")
    return step


def _split(e: np.ndarray, dt: float) -> list[np.ndarray]:
    """``e`` (N, 3) split into the bands of :data:`BANDS` (each (N, 3)); frequencies above the last
    band's top (none at 100 Hz sampling) go to the last band."""
    n = len(e)
    spec = np.fft.rfft(e, axis=0)
    freq = np.fft.rfftfreq(n, dt)
    out = []
    for i, (lo, hi) in enumerate(BANDS):
        mask = (freq >= lo) & ((freq < hi) | (i == len(BANDS) - 1))
        out.append(np.fft.irfft(spec * mask[:, None], n=n, axis=0))
    return out


def block_means(t_s: np.ndarray, x: np.ndarray, block_s: float = MINUTE_S) -> np.ndarray:
    """Means (M, 3) of ``x`` (N, 3) over whole consecutive blocks of ``block_s`` s from ``t_s[0]``."""
    k = np.floor((np.asarray(t_s) - t_s[0]) / block_s).astype(int)
    whole = int(np.floor((t_s[-1] - t_s[0]) / block_s + 1e-9))
    if whole < 1:
        return np.empty((0, x.shape[1]))
    keep = k < whole
    sums = np.zeros((whole, x.shape[1]))
    np.add.at(sums, k[keep], x[keep])
    return sums / np.bincount(k[keep], minlength=whole)[:, None]


def _rms3(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.einsum("ij,ij->i", e, e)))) if len(e) else float("nan")


def band_errors(t_s: np.ndarray, error: np.ndarray) -> dict[str, float]:
    """3-D RMS (m/s) of ``error`` (N, 3) m/s at uniform times ``t_s`` (N,) s per band of
    :data:`BAND_NAMES` (module docstring)."""
    error = np.asarray(error, dtype=float)
    if error.ndim != 2 or error.shape[1] != 3 or error.shape[0] != len(t_s):
        raise FusionError(f"error must have shape ({len(t_s)}, 3), got {error.shape}")
    dt = _uniform_step(t_s)
    parts = _split(error, dt)
    out = {name: _rms3(p) for name, p in zip(BAND_NAMES, parts, strict=False)}
    out["1-min"] = _rms3(block_means(t_s, error))
    out["total"] = _rms3(error)
    return out


def band_z(t_s: np.ndarray, error: np.ndarray, sigma: np.ndarray) -> dict[str, float]:
    """RMS over the axes of the normalised error ``error/sigma`` (per axis, both (N, 3)) in each of
    the four bands and in total (keys of :data:`BAND_NAMES` but ``1-min``: a per-sample σ says
    nothing of a mean's). The bands' squares add up to the total's, which is 1 for an honest σ;
    a band's share shows where the error sits against where the filter believes it sits."""
    z = np.asarray(error, dtype=float) / np.asarray(sigma, dtype=float)
    dt = _uniform_step(t_s)
    out = {name: _rms3(p) / np.sqrt(3.0) for name, p in zip(BAND_NAMES, _split(z, dt), strict=False)}
    out["total"] = _rms3(z) / np.sqrt(3.0)
    return out


ORACLE_BANDS = 40
"""Geometric sub-bands of :func:`oracle_error`, from the record's lowest frequency to Nyquist (about ten a
decade over a 10-minute record at 100 Hz)."""


def oracle_error(t_s: np.ndarray, errors: list[np.ndarray], sub_bands: int = ORACLE_BANDS) -> float:
    """3-D RMS (m/s) of the best blend of estimates whose errors are ``errors`` (each (N, 3) m/s, at
    uniform ``t_s`` (N,) s): ``Σ w_i e_i`` with ``Σ w_i = 1`` and real weights of their own in each of
    ``sub_bands`` geometric frequency bands (the DC bin in the lowest), shared by the three axes and
    chosen by least squares against the error itself — i.e. with the truth known (in the lowest
    bands, a handful of bins, the fit is optimistic). A zero-phase complementary filter of these
    estimates (real weights that vary with frequency, chosen without the truth) does no better, up
    to how far its best weights vary within one band; a filter with phase is not bounded by it.
    Parseval over the rfft bins (DC and Nyquist once, the others twice)."""
    dt = _uniform_step(t_s)
    n = len(t_s)
    spectra = [np.fft.rfft(np.asarray(e, dtype=float), axis=0) for e in errors]  # (F, 3) each
    freq = np.fft.rfftfreq(n, dt)
    weight = np.full(len(freq), 2.0)
    weight[0] = 1.0
    if n % 2 == 0:
        weight[-1] = 1.0
    edges = np.concatenate([[0.0], np.geomspace(freq[1], freq[-1], sub_bands + 1)[1:-1], [np.inf]])
    power = 0.0
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        sel = (freq >= lo) & (freq < hi)
        if not sel.any():
            continue
        root = np.sqrt(weight[sel])[:, None]
        base = (spectra[0][sel] * root).ravel()
        if len(spectra) > 1:
            D = np.stack([((s[sel] - spectra[0][sel]) * root).ravel() for s in spectra[1:]], axis=1)
            w, *_ = np.linalg.lstsq(np.vstack([D.real, D.imag]), -np.concatenate([base.real, base.imag]), rcond=None)
            base = base + D @ w
        power += float(np.sum(np.abs(base) ** 2))
    return float(np.sqrt(power)) / n
