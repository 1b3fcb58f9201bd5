"""The live-fusion screen: terminal plots of the filter's output as it runs.

The session's :class:`fusion.live.feed.LiveFeed` (attached by :meth:`DeckApp.start_fusion`
on first view) filters in the session's fusion thread; this screen only reads its recent
estimates, about seven times a second, and redraws six plots: Δv (b), ADV-head velocity (NED),
the current (NED, from the ADV's water velocity; "no ADV" without an ADV), the normalised innovation squared (filter
health: the monitored gyro innovation has ``fusion.product.quality.NIS_DOF`` = 2 components, so a healthy NIS is χ²₂ —
mean 2, median 1.39 — and 5.99 is its 95 % bound), gyro and accelerometer biases (μ).
"""

from __future__ import annotations

import time

import numpy as np
from scipy.stats import chi2
from textual.app import ComposeResult
from textual.containers import Grid
from textual.screen import Screen
from textual.widgets import Footer, Header, Static
from textual_plotext import PlotextPlot

from fusion.product.quality import NIS_DOF

REFRESH_S = 0.15  # s: ≥ 5 Hz with margin for timer jitter
SPAN_S = 30.0     # seconds of history plotted
MAX_POINTS = 60   # per series, "hd" markers: a redraw of all six plots builds in ~25 ms
NIS_95 = float(chi2.ppf(0.95, NIS_DOF))  # χ²(2) 95 % point, 5.99
PLOTS = (("fz-dv", "Δv b mm/s xyz"), ("fz-adv", "ADV head m/s NED"), ("fz-current", "current m/s NED"),
         ("fz-nis", f"NIS ({NIS_DOF} ok, {NIS_95:.1f} 95%)"), ("fz-bg", "gyro bias mrad/s xyz"),
         ("fz-ba", "acc bias mm/s² xyz"))


class FusionScreen(Screen):
    """Live fusion plots (module notes)."""

    BINDINGS = [("r", "restart", "Restart filter"), ("p", "pause", "Pause")]

    def __init__(self):
        super().__init__()
        self.paused = False
        self.redraws = 0
        self.key_handled_s = 0.0  # monotonic time the last key action of this screen ran

    def compose(self) -> ComposeResult:
        yield Header()
        yield Static(id="fz-state")
        with Grid(id="fz-grid"):
            for pid, _ in PLOTS:
                yield PlotextPlot(id=pid)
        yield Footer(compact=True, show_command_palette=False)

    def on_mount(self) -> None:
        self.app.start_fusion()
        self.set_interval(REFRESH_S, self.redraw)
        self.redraw()

    def action_restart(self) -> None:
        self.app.start_fusion(restart=True)
        self.notify("live filter restarted with the configuration in force")

    def action_pause(self) -> None:
        self.paused = not self.paused
        self.key_handled_s = time.monotonic()

    def state_text(self, feed, estimates: list, stats: dict) -> str:
        session = self.app.session
        if session.fusion_error:
            return f"[red]{session.fusion_error}[/]"
        if feed is None:
            return "[yellow]live fusion off[/]"
        if feed.unavailable:
            return f"[yellow]{feed.unavailable}[/]"
        if not session.logging:
            return "[yellow]not logging — press l to start the devices[/]"
        if not estimates:
            return "[yellow]waiting for GX3 and PHINS samples[/]"
        s = stats
        last = estimates[-1]
        health = "[green]converged[/]" if last.converged else "[yellow]converging[/]"
        return (f"{health}  {s['processed']} samples  cost {s['cost_ms_median']:.2f} ms/sample  "
                f"lag {max(0.0, (session.now_s() or last.t_s) - last.t_s) * 1e3:.0f} ms  "
                f"{'[b]paused[/]' if self.paused else ''}")

    def current_series(self, feed, currents: list, t_last: float):
        """((t (K,) s before ``t_last``, current (K, 3) m/s NED), "") of the last SPAN_S, or (None, why not)."""
        if not self.app.session.has_adv:
            return None, "no ADV"
        currents = [c for c in currents if c.t_s >= t_last - SPAN_S]
        if not currents:
            note = self.app.session.adv_note
            return None, (note if note else "ADV: no velocity yet" if not feed.adv_seen else "ADV: waiting")
        step = max(1, len(currents) // MAX_POINTS)
        chosen = currents[::step]
        return (np.array([c.t_s for c in chosen]) - t_last, np.array([c.current_ned_mps for c in chosen])), ""

    def redraw(self) -> None:
        feed = self.app.session.feed
        estimates, currents, stats = feed.snapshot() if feed is not None else ([], [], {})
        self.query_one("#fz-state", Static).update(self.state_text(feed, estimates, stats))
        if self.paused or not estimates:
            return
        t = np.array([e.t_s for e in estimates])
        keep = t >= t[-1] - SPAN_S
        step = max(1, int(keep.sum()) // MAX_POINTS)
        chosen = [e for e, k in zip(estimates, keep, strict=True) if k][::step]
        t_last = t[-1]
        t = np.array([e.t_s for e in chosen]) - t_last
        series = {  # colours in plotext order: x/N blue, y/E green, z/D red
            "fz-dv": np.array([e.dv_b_mps for e in chosen]) * 1e3,
            "fz-adv": np.array([e.v_adv_ned_mps for e in chosen]),
            "fz-nis": np.array([[e.nis] for e in chosen]),
            "fz-bg": np.array([e.gyro_bias_radps for e in chosen]) * 1e3,
            "fz-ba": np.array([e.accel_bias_mps2 for e in chosen]) * 1e3,
        }
        current, current_note = self.current_series(feed, currents, t_last)
        for pid, title in PLOTS:
            widget = self.query_one(f"#{pid}", PlotextPlot)
            plt = widget.plt
            plt.clear_data()
            plt.clear_figure()
            plt.title(title)
            if pid == "fz-current" and current is None:
                plt.text(current_note, x=0.5, y=0.5, alignment="center")
                plt.xlim(0, 1)
                plt.ylim(0, 1)
                plt.xticks([])
                plt.yticks([])
            elif pid == "fz-current":
                for i in range(3):
                    plt.plot(current[0].tolist(), current[1][:, i].tolist(), marker="hd")
            else:
                values = series[pid]
                for i in range(values.shape[1]):
                    plt.plot(t.tolist(), values[:, i].tolist(), marker="hd")
                if pid == "fz-nis":
                    plt.hline(NIS_95, "red")
            widget.refresh()
        self.redraws += 1
