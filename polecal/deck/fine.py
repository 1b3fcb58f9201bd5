"""The fine-alignment screen: collect while the vehicle is moved, watch the coverage, solve, accept.

* Coverage (live, twice a second, in a thread worker): the session's buffers since the
  collection began go through the calibration layer's own measures — PHINS intervals
  (:func:`calib.fine_align_data.phins_intervals`), the closed-form rotation
  (:func:`calib.fine_align_init.robust_closed_form`) and :func:`calib.excitation.measure_excitation`
  against the residual noise in the motion's band (:func:`calib.fine_align_spectrum.band_noise`):
  motion per body axis, the rotation 1σ it predicts about each principal axis against the
  solver's limit (the progress bar), and :func:`calib.excitation.check_rotation_observable`'s
  verdict naming the missing motion.
* After solving, the residuals against time and their spectrum beside the fitted residual model,
  with the pole's flex band (:func:`calib.report_plots.residual_spectra`, as ``--plot`` draws them).
* Solve (thread worker): a complete copy of the session's MCAP log
  (:meth:`DeckSession.snapshot_log`) goes through :func:`polecal.fine_run.solve_fine_arrays` —
  the code ``polecal align fine SNAPSHOT --window T0:T1`` runs, so both give the same answer.
* Accept: :func:`polecal.fine_run.accepted_config` — the update ``--write-config`` makes — written by
  :meth:`DeckApp.accept_config`.
"""

from __future__ import annotations

import math
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from rich.markup import escape
from textual import work
from textual.app import ComposeResult
from textual.screen import Screen
from textual.widgets import Footer, Header, Static
from textual_plotext import PlotextPlot

from acq.errors import PolecalError
from calib import frames
from calib.errors import CalibrationError
from calib.excitation import Excitation, axis_name, check_rotation_observable, measure_excitation
from calib.fine_align import FineAlignOptions, FineAlignResult
from calib.fine_align_data import gyro_run, phins_intervals, select_intervals
from calib.fine_align_init import robust_closed_form
from calib.fine_align_spectrum import band_noise, clipped
from polecal.fine_run import accepted_config, solve_fine_arrays

__all__ = ["FineScreen", "coverage", "fine_residuals_b"]

BAR = 20
FULL_RATE_DPS = 5.0  # body-rate RMS that fills a motion bar


def coverage(t_gx3, gyro_mu, t_phins, rph, options: FineAlignOptions | None = None) -> Excitation:
    """Excitation of the data so far (GX3 t (M,) s, ω (M, 3) rad/s μ; PHINS t (N,) s, roll/pitch/heading
    (N, 3) rad), measured as the solver measures it; raises :class:`CalibrationError` when too few."""
    options = options or FineAlignOptions()
    phins = phins_intervals(t_phins, frames.quat_from_rph(*np.asarray(rph).T), gap_factor=options.phins_gap_factor,
                            coning=options.coning, accel_window_s=options.accel_window_s)
    gyro = gyro_run(t_gx3, gyro_mu, options.gx3_gap_factor)
    keep = select_intervals(phins, gyro, window=None, time_offset_s=0.0, margin_s=0.0)
    if keep.sum() < options.min_intervals:
        raise CalibrationError(f"{int(keep.sum())} PHINS intervals so far (need {options.min_intervals})")
    omega_b = phins.omega_b[keep]
    omega_mu = gyro.integral.mean(phins.t_start[keep], phins.t_end[keep])
    R, _, res = robust_closed_form(omega_b, omega_mu, options.huber_scale)
    # the pole's modes do not count against the motion, nor does a stretch turned by hand (as the solver's check)
    noise = band_noise(phins.t_start[keep], phins.t_end[keep], clipped(res, options.huber_scale), omega_b)
    return measure_excitation(omega_b, omega_mu, R, phins.alpha_b[keep], noise)


def fine_residuals_b(result: FineAlignResult, imu, nav) -> tuple[np.ndarray, np.ndarray]:
    """(t (K,) s from the window start, residual (K, 3) °/s in b): aligned GX3 rates − PHINS rates
    from attitude over the same intervals (delta-angle matching), inside the result's window."""
    from calib.rates import integrate_rates_over_intervals, rates_from_attitude

    q = frames.quat_from_rph(nav.roll_rad, nav.pitch_rad, nav.heading_rad)
    t_mid, omega_b = rates_from_attitude(nav.t_s, q)
    t_g = result.gx3_to_phins_time(imu.t_s)
    inside = (nav.t_s[:-1] >= max(t_g[0], result.window[0])) & (nav.t_s[1:] <= min(t_g[-1], result.window[1]))
    if inside.sum() < 2:
        return np.empty(0), np.empty((0, 3))
    edges = np.concatenate([nav.t_s[:-1][inside], nav.t_s[1:][inside][-1:]])
    aligned_mu = integrate_rates_over_intervals(t_g, np.asarray(imu.gyro_radps) - result.gyro_bias_radps, edges)
    aligned_b = frames.rotate(frames.conjugate(result.q_b_to_mu), aligned_mu)
    return t_mid[inside] - result.window[0], np.degrees(aligned_b - omega_b[inside])


def _bar(fraction: float, width: int = BAR) -> str:
    n = int(round(min(max(fraction, 0.0), 1.0) * width))
    return "█" * n + "░" * (width - n)


def coverage_text(exc: Excitation, options: FineAlignOptions) -> str:
    """Motion per body axis, progress (predicted rotation 1σ per principal axis against the
    solver's limit) and the observability verdict, three lines (rich markup)."""
    rms = np.degrees(exc.rate_rms_radps)
    motion = "motion " + "  ".join(f"{a} {_bar(r / FULL_RATE_DPS, 6)} {r:4.1f}°/s"
                                   for a, r in zip(("roll", "pitch", "yaw"), rms, strict=True))
    limit = math.radians(options.max_rotation_sigma_deg)
    sig = exc.rotation_sigma_rad
    worst = float(np.max(sig))
    progress = 0.0 if not np.isfinite(worst) else min(1.0, limit / worst)
    sig_text = " ".join(f"{_principal_label(exc.principal_axes_b[:, i])} "
                        + ("∞" if not np.isfinite(s) else ">10" if math.degrees(s) > 10.0 else f"{math.degrees(s):.3f}")
                        for i, s in enumerate(sig))
    bar = (f"progress {_bar(progress, 12)} {progress * 100:3.0f}%  1σ about motion axes {sig_text}° "
           f"≤ {options.max_rotation_sigma_deg:g}°")
    return "\n".join([motion, bar, _verdict(exc, limit)])


def _principal_label(axis_b) -> str:
    """Short name of a principal motion axis (3,), b: roll/pitch/yaw when within 25° of a body axis."""
    name = axis_name(axis_b)
    for word in ("roll", "pitch", "yaw"):
        if f"({word})" in name:
            return word
    return "[" + ",".join(f"{v:+.1f}" for v in np.asarray(axis_b) / np.linalg.norm(axis_b)) + "]"


def _verdict(exc: Excitation, limit_rad: float) -> str:
    """:func:`calib.excitation.check_rotation_observable`'s verdict in one line: observable, the
    unobservable axis with the motion it needs, or keep moving (rich markup)."""
    try:
        check_rotation_observable(exc, limit_rad)
    except CalibrationError as refusal:
        text = str(refusal)
        if "is unobservable" in text and "Add " in text:
            axis = text[text.index("the rotation about") + len("the rotation about "):text.index(" is unobservable")]
            remedy = text[text.index("Add "):].split(" (")[0].split(",")[0]
            return f"[yellow]rotation about {axis} unobservable: {remedy.lower()}[/]"
        return "[yellow]keep moving: the rotation 1σ is still above its limit[/]"
    return "[b green]observable: press s to solve[/]"


def result_text(result: FineAlignResult) -> str:
    """The solution with its 1σ, three lines (rich markup)."""
    s = result.sigma
    q = frames.canonical(result.q_b_to_mu)
    head = "[b green]converged[/]" if result.success else "[b yellow]not converged[/]"
    coarse = "" if result.angle_from_coarse_deg is None else f" {result.angle_from_coarse_deg:.2f}° from coarse"
    rot = "/".join(f"{v:.2f}" for v in s["rotation_mrad"])
    bias = "/".join(f"{v * 1e3:+.3f}" for v in result.gyro_bias_radps)
    bias_sigma = "/".join(f"{v * 1e3:.2f}" for v in s["gyro_bias_radps"])
    return "\n".join([
        f"{head} q_b_to_mu [{' '.join(f'{v:+.5f}' for v in q)}]{coarse}",
        f"rot 1σ body x/y/z {rot} mrad  bias μ {bias} ±{bias_sigma} mrad/s",
        f"τ {result.time_offset_s * 1e3:+.2f}±{s['time_offset_s'] * 1e3:.2f} ms  skew {result.clock_skew_ppm:+.0f}"
        f"±{s['clock_skew_ppm']:.0f} ppm  RMS {math.degrees(result.residual_rms_radps):.3f}°/s  (enter accepts)"])


class FineScreen(Screen):
    """Fine alignment from the motion since ``b`` was pressed (module notes)."""

    BINDINGS = [("b", "begin", "Begin"), ("s", "solve", "Solve"), ("t", "toggle_time", "Time"),
                ("enter", "accept", "Accept")]

    def __init__(self):
        super().__init__()
        self.options = FineAlignOptions()
        self.begin_s: float | None = None     # session time (s) the collection began
        self.estimate_time = True
        self.excitation: Excitation | None = None
        self.result: FineAlignResult | None = None
        self.span: tuple[float, float] | None = None  # the --window used, s from the log start
        self.log_used: Path | None = None
        self.solving = False
        self.spectrum_title = ""  # the residual spectrum's title (flex band), once solved
        self.status = ""

    def compose(self) -> ComposeResult:
        yield Header()
        yield Static(id="fine-cover")
        yield Static(id="fine-result")
        yield PlotextPlot(id="fine-plot")
        yield Footer(compact=True, show_command_palette=False)

    def on_mount(self) -> None:
        self.query_one("#fine-plot", PlotextPlot).plt.title("residuals after solving (s)")
        self.set_interval(0.5, self.tick)
        self.show()

    def tick(self) -> None:
        if self.begin_s is None:
            now = self.app.session.now_s()
            if now is None:
                return
            self.begin_s = now
        self.measure()

    @work(thread=True, exclusive=True, group="fine-coverage")
    def measure(self) -> None:
        """Coverage of the buffered samples since :attr:`begin_s` (thread worker)."""
        session = self.app.session
        t_g, omega = session.gx3_rates(self.begin_s)
        t_p, rph = session.phins_attitude(self.begin_s)
        try:
            exc = coverage(t_g, omega, t_p, rph, self.options)
            status = ""
        except CalibrationError as exc_:
            exc, status = None, str(exc_)
        self.app.call_from_thread(self._measured, exc, status)

    def _measured(self, exc: Excitation | None, status: str) -> None:
        self.excitation = exc
        if not self.solving and self.result is None:
            self.status = status
        self.show()

    def show(self) -> None:
        session = self.app.session
        now = session.now_s()
        since = "" if self.begin_s is None or now is None else f" {now - self.begin_s:.0f} s"
        head = (f"[b]fine alignment[/]{since} (time {'estimated' if self.estimate_time else 'fixed'}) — "
                "move the vehicle about all axes")
        if now is None:
            head = f"[yellow]waiting for GX3 samples — {escape(session.why_no_samples('gx3'))}[/]"
        cover = coverage_text(self.excitation, self.options) if self.excitation is not None else ""
        self.query_one("#fine-cover", Static).update(head + ("\n" + cover if cover else ""))
        body = result_text(self.result) if self.result is not None else ""
        if self.status:
            body = (body + "\n" if body else "") + self.status
        self.query_one("#fine-result", Static).update(body)

    def action_begin(self) -> None:
        self.begin_s = self.app.session.now_s()
        self.result, self.excitation, self.status = None, None, "collection restarted"
        self.show()

    def action_toggle_time(self) -> None:
        self.estimate_time = not self.estimate_time
        self.show()

    def action_solve(self) -> None:
        session = self.app.session
        if self.solving:
            return
        if self.begin_s is None or session.to_log_time(self.begin_s) is None:
            self.notify("nothing collected: logging must be on", severity="warning")
            return
        self.solving, self.status = True, "[yellow]solving…[/]"
        self.show()
        self.solve(session.to_log_time(self.begin_s), session.to_log_time(session.now_s()))

    @work(thread=True, exclusive=True, group="fine-solve")
    def solve(self, t0_log: float, t1_log: float) -> None:
        """Snapshot the log and run the fine alignment on the collected span (thread worker)."""
        from acq.log.arrays import load_log_arrays
        from polecal.commands.logwindow import log_start

        session = self.app.session
        base = session.paths[-1]
        try:
            path = session.snapshot_log(base.with_name(base.stem + ".fine.mcap"))
            arrays = load_log_arrays(path)
            start = log_start(arrays)
            span = (float(t0_log - start), float(t1_log - start))
            result = solve_fine_arrays(arrays, self.app.config, span, self.estimate_time)
            residuals = fine_residuals_b(result, arrays.gx3, arrays.phins)
        except PolecalError as exc:
            self.app.call_from_thread(self._solved, None, None, None, None, str(exc))
            return
        self.app.call_from_thread(self._solved, result, residuals, span, path, "")

    def _solved(self, result, residuals, span, path, error: str) -> None:
        self.solving = False
        self.result, self.span, self.log_used = result, span, path
        self.status = f"[red]{error}[/]" if error else f"solved from {path.name} --window {span[0]:.1f}:{span[1]:.1f}"
        if residuals is not None:
            self.plot(*residuals)
        self.show()

    def plot(self, t_s: np.ndarray, residual_dps: np.ndarray) -> None:
        """Residuals against time (left) and their spectrum beside the fitted residual model with
        the flex band (right; :func:`calib.report_plots.residual_spectra`, as ``--plot`` draws it)."""
        from calib.report_plots import residual_spectra

        plt = self.query_one("#fine-plot", PlotextPlot).plt
        plt.clear_data()
        plt.clear_figure()
        plt.subplots(1, 2)
        plt.subplot(1, 1)
        step = max(1, len(t_s) // 400)
        for i, axis in enumerate("xyz"):
            plt.plot(t_s[::step].tolist(), residual_dps[::step, i].tolist(), label=axis, marker="braille")
        plt.title("aligned GX3 − PHINS rate (°/s, b)")
        plt.xlabel("s")
        plt.subplot(1, 2)
        f, measured, fm, model, title = residual_spectra(self.result, t_s + self.result.window[0], residual_dps, 256)
        self.spectrum_title = title
        if f.size:
            plt.plot(f[1:].tolist(), np.log10(measured[1:]).tolist(), label="measured", marker="braille")
            if fm is not None:
                pick = np.linspace(1, fm.size - 1, min(fm.size - 1, 300)).astype(int)
                plt.plot(fm[pick].tolist(), np.log10(model[pick]).tolist(), label="model", marker="braille")
            band = self.result.flex
            if band is not None:
                plt.vline(band["low_hz"])
                plt.vline(band["high_hz"])
        plt.title(title if len(title) < 40 else title.split(",")[0])
        plt.xlabel("Hz (log10 (°/s)²/Hz)")
        self.query_one("#fine-plot", PlotextPlot).refresh()

    def action_accept(self) -> None:
        if self.result is None:
            self.notify("no fine alignment to accept: press s to solve", severity="warning")
            return
        when = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
        span = f" --window {self.span[0]:.1f}:{self.span[1]:.1f}" if self.span else ""
        updated = accepted_config(self.app.config, self.result,
                                  f"polecal deck fine alignment {self.log_used}{span} on {when}")
        try:
            path = self.app.accept_config(updated)
        except (PolecalError, OSError) as exc:
            self.notify(f"config not written: {exc}", severity="error")
            return
        self.notify(f"fine alignment written to {path}")
