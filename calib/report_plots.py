"""Calibration report figures (PNG, matplotlib's Agg canvas; no pyplot, no global backend).

:func:`plot_axis_check` draws the axis-check figure after the report's Fig. 1.2: the rates of
each axis against time, one panel per axis, with every detected rotation shaded on the panel
of the axis it was measured on and labelled with what was intended and how it read.
:func:`plot_fine_align` draws the fine-alignment figure after the report's Fig. 1.1: PHINS body
rates from attitude, the raw GX3 rates, the GX3 rates rotated into the body frame with the
fitted mount, bias and time model, and the norm of their difference, with the batch shaded;
then the spectrum of that difference beside the fitted residual model (DESIGN.md §5.9,
:mod:`calib.fine_align_spectrum`), with the pole's flex band shaded.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from calib.axis_check import AXES, AxisCheckResult, parse_axis_label
from calib.errors import CalibrationError

__all__ = ["plot_axis_check", "plot_fine_align", "residual_spectra"]

COLOURS = {"ok": "tab:green", "wrong": "tab:red", "impure": "tab:orange", "not-found": "tab:gray",
           "no-response": "tab:red", "extra": "lightgray"}


def _shade(ax, t0: float, t1: float, colour: str, text: str, y: float, alpha: float = 0.25) -> None:
    ax.axvspan(t0, t1, color=colour, alpha=alpha, lw=0)
    ax.text(0.5 * (t0 + t1), y, text, ha="center", va="top", fontsize=7, clip_on=True)


def plot_axis_check(result: AxisCheckResult, t_s, omega, path,
                    time_origin: tuple[float, str] | None = None) -> Path:
    """Write the axis-check figure of ``result`` to ``path`` (PNG); returns the path.

    Parameters
    ----------
    result : of :func:`calib.axis_check.axis_check` on these rates.
    t_s : (N,) s. omega : (N, 3) rad/s, sensor frame (plotted in deg/s).
    path : output file. Raises :class:`calib.errors.CalibrationError` when it cannot be written.
    time_origin : ``(t_s, name)``: the time axis in seconds from it (e.g. the log start).
    """
    t0, origin = time_origin or (0.0, None)
    t = np.asarray(t_s, dtype=float) - t0
    w = np.degrees(np.asarray(omega, dtype=float))
    if t.ndim != 1 or w.shape != (t.size, 3):
        raise CalibrationError(f"plot_axis_check needs t_s (N,) and omega (N, 3), "
                               f"got {t.shape} and {w.shape}")
    fig = Figure(figsize=(11, 7), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, 1, sharex=True)
    top = max(float(np.abs(w).max()) if w.size else 1.0, 1.0) * 1.45  # room for the labels
    for i, ax in enumerate(axes):
        ax.plot(t, w[:, i], lw=0.8, color="black")
        ax.set_ylim(-top, top)
        verdict = result.axes[AXES[i]].verdict
        ax.set_ylabel(f"{AXES[i]} rate (deg/s)\n{verdict}",
                      color="tab:green" if verdict == "ok" else "tab:red", fontsize=9)
        ax.axhline(0.0, color="gray", lw=0.5)
        ax.grid(True, alpha=0.3)
    y = 0.97 * top
    if result.mode == "unguided":
        for seg in result.segments:
            status = "ok" if seg.purity >= result.purity_min else "impure"
            text = f"{seg.label}\n{seg.purity:.2f}"
            _shade(axes[seg.axis], seg.start_s - t0, seg.end_s - t0, COLOURS[status], text, y)
    else:
        for trial in result.trials:
            if trial.start_s is None:
                continue
            row = parse_axis_label(trial.measured or trial.intended)[0]
            reading = trial.measured or "none"
            _shade(axes[row], trial.start_s - t0, trial.end_s - t0, COLOURS[trial.status],
                   f"{trial.intended}→{reading}\n{trial.status}", y)
            if trial.return_segment is not None:
                seg = result.segments[trial.return_segment]
                _shade(axes[seg.axis], seg.start_s - t0, seg.end_s - t0, COLOURS[trial.status], "return", y, alpha=0.1)
        for index in result.extra_segments:
            seg = result.segments[index]
            _shade(axes[seg.axis], seg.start_s - t0, seg.end_s - t0, COLOURS["extra"], f"{seg.label}\n(extra)", y)
    axes[-1].set_xlabel("time (s)" if origin is None else f"time from {origin} (s)")
    fig.suptitle(f"{result.sensor} axis check ({result.mode}): {result.verdict_word}")
    problems = [v.message for v in result.axes.values() if not v.ok]
    fig.tight_layout(rect=(0.0, 0.03 * len(problems), 1.0, 1.0))
    for k, message in enumerate(problems):
        fig.text(0.01, 0.03 * (len(problems) - k - 1) + 0.005, message, fontsize=8, color="tab:red")
    path = Path(path)
    try:
        fig.savefig(path, format="png")
    except OSError as exc:
        raise CalibrationError(f"{path}: cannot write the axis-check figure ({exc.strerror})") from None
    return path


def residual_spectra(result, t_s, residual_dps, segment: int = 4096):
    """Spectra of the fine-alignment residual, measured and fitted (the figure's and the deck's panel).

    t_s : (K,) s, PHINS interval mid times; residual_dps : (K, 3) °/s, aligned GX3 − PHINS rates.
    Returns ``(f_hz (F,), measured (F,), f_model_hz (G,) or None, model (G,) or None, title)``:
    one-sided PSDs in (°/s)²/Hz summed over the axes (rotation-invariant) — Welch's inside the
    result's window, and the fitted residual model ``2T tr S(f)`` (:mod:`calib.fine_align_spectrum`)
    — and a title naming the flex band (:attr:`calib.fine_align.FineAlignResult.flex`).
    """
    from scipy.signal import welch

    t = np.asarray(t_s, dtype=float)
    inside = (t >= result.window[0]) & (t <= result.window[1])
    r = np.asarray(residual_dps, dtype=float)[inside]
    if r.shape[0] < 16:
        return np.empty(0), np.empty(0), None, None, "residual spectrum: too few intervals"
    step = float(np.median(np.diff(t[inside])))
    f, psd = welch(r, fs=1.0 / step, nperseg=min(r.shape[0], segment), axis=0)
    model, fm, power = result.residual_model, None, None
    if model is not None:
        fm = model.frequencies_hz
        power = 2.0 * model.step_s * np.degrees(np.degrees(np.trace(model.S, axis1=1, axis2=2).real))
    band = result.flex
    title = "residual spectrum: no flex band above the noise floor"
    if band is not None:
        title = (f"pole flex {band['low_hz']:.2f}–{band['high_hz']:.2f} Hz, peak {band['peak_hz']:.2f} Hz, "
                 f"≈ {np.degrees(band['tilt_rms_rad']):.3f}° RMS (seen through {1.0 / model.step_s:g} Hz intervals)")
    return f, psd.sum(axis=1), fm, power, title


def _residual_spectrum(ax, result, t_s: np.ndarray, residual_b: np.ndarray) -> None:
    """Panel: :func:`residual_spectra` with the flex band shaded."""
    f, psd, fm, power, title = residual_spectra(result, t_s, np.degrees(residual_b))
    if f.size == 0:
        return
    ax.semilogy(f[1:], psd[1:], lw=0.6, color="k", label="GX3 − PHINS, measured")
    if fm is not None:
        ax.semilogy(fm[1:], power[1:], lw=1.2, color="tab:red", label="fitted residual model (GLS weights)")
    band = result.flex
    if band is not None:
        ax.axvspan(band["low_hz"], band["high_hz"], color="tab:orange", alpha=0.2, lw=0, label="flex band")
    ax.set_title("residual spectrum: " + title, fontsize=9)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("(°/s)²/Hz")
    ax.legend(loc="upper right", fontsize=7)
    ax.grid(alpha=0.3, which="both")


def plot_fine_align(result, t_gx3, gyro_mu, t_phins, q_b_to_w, path) -> Path:
    """Write the fine-alignment figure (report Fig. 1.1) of ``result`` to ``path`` (PNG).

    t_gx3 : (M,) s, GX3 times; gyro_mu : (M, 3) rad/s, μ. t_phins : (N,) s; q_b_to_w : (N, 4)
    PHINS attitude. The aligned GX3 rates are ``R_bμᵀ (ω̃_μ − b_g)`` on the PHINS time base, averaged
    over the same attitude intervals as the PHINS rates (delta-angle matching).
    """
    from calib import frames
    from calib.rates import integrate_rates_over_intervals, rates_from_attitude

    t_mid, omega_b = rates_from_attitude(t_phins, q_b_to_w)
    t_g = result.gx3_to_phins_time(t_gx3)
    inside = (t_phins[:-1] >= t_g[0]) & (t_phins[1:] <= t_g[-1])
    edges = np.concatenate([t_phins[:-1][inside], t_phins[1:][inside][-1:]])
    aligned_mu = integrate_rates_over_intervals(t_g, np.asarray(gyro_mu) - result.gyro_bias_radps, edges)
    aligned_b = frames.rotate(frames.conjugate(result.q_b_to_mu), aligned_mu)
    t_in, omega_in = t_mid[inside], omega_b[inside]
    t0 = t_in[0]
    fig = Figure(figsize=(11, 11))
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(5, 1)
    axes = [fig.add_subplot(grid[0])]
    axes += [fig.add_subplot(grid[i], sharex=axes[0]) for i in range(1, 4)]
    labels = ("x", "y", "z")
    panels = ((axes[0], t_in, omega_in, "PHINS body rates from attitude (°/s)"),
              (axes[1], np.asarray(t_gx3), np.asarray(gyro_mu), "GX3 raw rates, μ (°/s)"),
              (axes[2], t_in, aligned_b, "GX3 rates aligned into b (°/s)"))
    for ax, t, w, title in panels:
        for i in range(3):
            ax.plot(t - t0, np.degrees(w[:, i]), lw=0.6, label=labels[i])
        ax.set_title(title, fontsize=9)
        ax.legend(loc="upper right", fontsize=7, ncol=3)
    residual = np.degrees(np.linalg.norm(aligned_b - omega_in, axis=1))
    axes[3].plot(t_in - t0, residual, lw=0.6, color="k")
    axes[3].set_title(f"|aligned GX3 − PHINS| (°/s), RMS of the fit {np.degrees(result.residual_rms_radps):.4f} °/s",
                      fontsize=9)
    axes[3].set_xlabel("time (s)")
    for ax in axes[:3]:
        ax.tick_params(labelbottom=False)
    for ax in axes:
        ax.axvspan(result.window[0] - t0, result.window[1] - t0, color="tab:blue", alpha=0.08, lw=0)
        ax.grid(alpha=0.3)
    _residual_spectrum(fig.add_subplot(grid[4]), result, t_in, aligned_b - omega_in)
    fig.suptitle(f"fine alignment: {result.angle_from_coarse_deg or 0:.3f}° from coarse, "
                 f"time offset {result.time_offset_s * 1e3:.2f} ms, skew {result.clock_skew_ppm:+.1f} ppm", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    return path
