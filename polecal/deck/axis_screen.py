"""The axis-check wizard screen: prompt, live rate gauges, automatic step detection, verdicts.

Each step's rotation is found live (:class:`polecal.deck.axis_steps.AxisWizard`); when all
six are done the verdict per axis with the calibration layer's technician message is shown
and the summary is written into the session's log (``/polecal/axis_check``) and, as text and
JSON, beside it (``<log>.axis_check.txt`` / ``.json``).
"""

from __future__ import annotations

import json

import numpy as np
from rich.markup import escape
from textual.app import ComposeResult
from textual.binding import Binding
from textual.screen import Screen
from textual.widgets import Footer, Header, Static

from calib.axis_check import USER_SIDE
from polecal.deck.axis_steps import AxisWizard, prompt

GAUGE_FULL_RADPS = 2.0
GAUGE_HALF_WIDTH = 24
LIVE_WINDOW_S = 0.3
STEP = Binding.Group("step")
"""The footer shows ↑ and ↓ as one group, ``↑↓ step``: with the global keys it fits 80 columns."""


def gauge(label: str, rate_radps: float) -> str:
    """One axis' rate as a centred bar (rich markup): left negative, right positive."""
    n = min(GAUGE_HALF_WIDTH, round(abs(rate_radps) / GAUGE_FULL_RADPS * GAUGE_HALF_WIDTH))
    left = " " * (GAUGE_HALF_WIDTH - n) + ("█" * n if rate_radps < 0 else " " * n)
    right = ("█" * n if rate_radps > 0 else " " * n) + " " * (GAUGE_HALF_WIDTH - n)
    return f"{label} [red]{left}[/]│[green]{right}[/] {rate_radps:+6.2f} rad/s"


class AxisCheckScreen(Screen):
    """Guided hand rotations about ±X, ±Y, ±Z of the GX3."""

    BINDINGS = [Binding("up", "select(-1)", "Prev step", group=STEP),
                Binding("down", "select(1)", "Next step", group=STEP),
                ("r", "retry", "Retry"), ("s", "save", "Save summary")]

    def __init__(self):
        super().__init__()
        self.wizard = AxisWizard()
        self.selected = 0
        self.saved = False

    def compose(self) -> ComposeResult:
        yield Header()
        yield Static(id="prompt")
        yield Static(id="gauges")
        yield Static(id="steps")
        yield Static(id="verdict")
        yield Footer(compact=True, show_command_palette=False)

    def on_mount(self) -> None:
        self.set_interval(0.25, self.tick)

    def tick(self) -> None:
        session = self.app.session
        now = session.now_s()
        if now is not None and self.wizard.t0_s is None:
            self.wizard.begin(now)
        if self.wizard.t0_s is not None and self.wizard.current is not None:
            t, omega = session.gx3_rates(self.wizard.since_s)
            if self.wizard.update(t, omega, self.vehicle_rates()) and self.wizard.result is not None and not self.saved:
                self.action_save()
        self.show(now)

    def vehicle_rates(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(t (M,) s, ‖ω_b‖ (M,) rad/s) of the vehicle since the wizard's record starts, from the PHINS
        attitude (None without PHINS attitude): the wizard passes over the rotations it made."""
        from calib import frames
        from calib.rates import rates_from_attitude

        t_b, rph = self.app.session.phins_attitude(self.wizard.since_s)
        if len(t_b) < 3 or np.any(np.diff(t_b) <= 0.0):
            return None
        t_mid, omega_b = rates_from_attitude(t_b, frames.quat_from_rph(*rph.T))
        return t_mid, np.linalg.norm(omega_b, axis=1)

    def show(self, now: float | None) -> None:
        session = self.app.session
        i = self.wizard.current
        if now is None:
            text = f"[yellow]waiting for GX3 samples — {escape(session.why_no_samples('gx3'))}[/]"
        elif i is None:
            text = "[b]all steps done[/]"
        else:
            text = f"[b]step {i + 1}/{len(self.wizard.steps)}:[/] {prompt(self.wizard.steps[i].label)}"
        self.query_one("#prompt", Static).update(text)
        rates = np.zeros(3)
        if now is not None:
            t, omega = session.gx3_rates(now - LIVE_WINDOW_S)
            if len(t):
                rates = omega.mean(axis=0)
        self.query_one("#gauges", Static).update("\n".join(gauge(a, r) for a, r in zip("XYZ", rates, strict=True)))
        lines = []
        for k, step in enumerate(self.wizard.steps):
            mark = ">" if k == self.selected else " "
            state = ("[green]done[/]" if step.done else "[yellow]now[/]" if k == i else "·")
            lines.append(f"{mark} {step.label}  {state}")
        self.query_one("#steps", Static).update("  ".join(lines))
        self.query_one("#verdict", Static).update(self.verdict_text())

    def verdict_text(self) -> str:
        result = self.wizard.result
        if result is None:
            return ""
        colour = "green" if result.passed else "red" if result.fault_found else "yellow"
        head = f"[b {colour}]{result.verdict_word}[/]"
        rows = [f"{head}  {result.sensor} axis check"]
        for v in result.axes.values():  # each message names its axis and says what to do
            rows.append(f"[{'green' if v.ok else 'red' if v.verdict not in USER_SIDE else 'yellow'}]{v.message}[/]")
        return "\n".join(rows)

    def action_select(self, delta: int) -> None:
        self.selected = (self.selected + delta) % len(self.wizard.steps)
        self.show(self.app.session.now_s())

    def action_retry(self) -> None:
        now = self.app.session.now_s()
        if now is None or self.wizard.t0_s is None:
            return
        self.wizard.retry(self.selected, now)
        self.saved = False
        self.notify(f"retry {self.wizard.steps[self.selected].label}: {prompt(self.wizard.steps[self.selected].label)}")

    def action_save(self) -> None:
        """Write the summary into the log and a report beside it."""
        if self.wizard.result is None:
            self.notify("the axis check is not finished", severity="warning")
            return
        session = self.app.session
        summary = self.wizard.to_dict()
        in_log = session.write_json("/polecal/axis_check", {"device": "gx3", "kind": "axis_check", **summary},
                                    "polecal.AxisCheck")
        base = session.paths[-1] if session.paths else session.out
        report = base.with_name(base.name + ".axis_check.txt")
        report.write_text(self.wizard.result.summary_text() + "\n")
        base.with_name(base.name + ".axis_check.json").write_text(json.dumps(summary, indent=2))
        self.saved = True
        self.notify(f"axis check saved: {report}" + ("" if in_log else " (not in a log: logging is off)"))
