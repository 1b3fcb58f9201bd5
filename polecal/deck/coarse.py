"""The coarse-alignment screen: configured mount, AHRS-based estimate, the angle between them.

The estimate is :func:`calib.coarse_align.coarse_from_ahrs` over the last ``WINDOW_S`` of
GX3 orientation (``M = R_wμ``) and PHINS attitude resampled to the GX3 times; accepting it
writes ``microstrain.q_b_to_mu`` into the config file.
"""

from __future__ import annotations

import numpy as np
from rich.markup import escape
from textual.app import ComposeResult
from textual.screen import Screen
from textual.widgets import Footer, Header, Static

from acq.errors import PolecalError
from calib import frames
from calib.coarse_align import (
    angle_between_deg,
    coarse_from_ahrs,
    coarse_from_config,
    q_mu_to_w_from_matrix,
    resample_attitude,
)
from calib.errors import CalibrationError

WINDOW_S = 10.0
RELATIVE_RATE_LIMIT_RADPS = 0.05  # |GX3 rate| − |vehicle rate| beyond this: the GX3 is not in its mount
SCATTER_LIMIT_DEG = 1.0
"""deg RMS: an estimate whose samples scatter more than this about it is refused. Two AHRS on one
rigid mount agree to ~0.1°; more means the GX3 was held turned (out of its mount) in the window."""


def quat_text(q) -> str:
    """A scalar-first quaternion, four decimals."""
    return "[" + ", ".join(f"{x:+.4f}" for x in q) + "]"


class CoarseScreen(Screen):
    """Configured vs AHRS-estimated mount ``q_b_to_mu``."""

    BINDINGS = [("e", "estimate", "Estimate"), ("h", "toggle_heading", "Heading"),
                ("enter", "accept", "Accept")]

    def __init__(self):
        super().__init__()
        self.heading_trusted = True
        self.estimate = None
        self.accepted = None  # the config file the shown estimate was accepted into

    def compose(self) -> ComposeResult:
        yield Header()
        yield Static(id="coarse")
        yield Footer(compact=True, show_command_palette=False)

    def on_mount(self) -> None:
        self.show()

    def show(self) -> None:
        q_cfg = self.app.config.microstrain.q_b_to_mu  # as the file writes it (its sign too)
        source = self.app.config.source
        lines = [f"configured mount  q_b_to_mu {quat_text(q_cfg)}",
                 f"                  ({'packaged defaults' if source == '<defaults>' else 'from ' + source})",
                 f"GX3 heading used: {'yes' if self.heading_trusted else 'no (roll/pitch only)'}", ""]
        if self.estimate is None:
            lines.append("press e to estimate from the last "
                         f"{WINDOW_S:.0f} s of GX3 orientation and PHINS attitude")
        else:
            est = self.estimate
            lines += [f"AHRS estimate     q_b_to_mu {quat_text(self.estimate_q())}",
                      f"angle between them: [b]{angle_between_deg(q_cfg, est.q_b_to_mu):.2f}°[/]",
                      est.message, "",
                      f"[green]accepted into {self.accepted}[/]" if self.accepted
                      else "enter accepts the estimate into the config"]
        self.query_one("#coarse", Static).update("\n".join(lines))

    def estimate_q(self) -> np.ndarray:
        """The estimated ``q_b_to_mu`` with the sign of the configured one (q and −q are the same
        rotation: the nearer sign makes the two read alike when they are close)."""
        q = np.asarray(self.estimate.q_b_to_mu, float)
        return -q if float(np.dot(q, self.app.config.microstrain.q_b_to_mu)) < 0.0 else q

    def action_toggle_heading(self) -> None:
        self.heading_trusted = not self.heading_trusted
        self.estimate, self.accepted = None, None
        self.show()

    def action_estimate(self) -> None:
        session = self.app.session
        now = session.now_s()
        if now is None:
            self.notify(f"no GX3 samples yet — {escape(session.why_no_samples('gx3'))}", severity="warning")
            return
        t_mu, m = session.gx3_orientation(now - WINDOW_S)
        t_b, rph = session.phins_attitude(now - WINDOW_S - 1.0)
        if len(t_mu) < 10 or len(t_b) < 2:
            self.notify("need GX3 orientation and PHINS attitude samples", severity="warning")
            return
        keep = (t_mu >= t_b[0]) & (t_mu <= t_b[-1]) & self._in_mount(t_mu, t_b, rph)
        if keep.sum() < 10:
            self.notify("the GX3 is turning against the vehicle: hold it still in its mount", severity="warning")
            return
        try:
            q_b_to_w = resample_attitude(t_b, frames.quat_from_rph(*rph.T), t_mu[keep])
            self.estimate = coarse_from_ahrs(q_mu_to_w_from_matrix(m[keep]), q_b_to_w,
                                             heading_trusted=self.heading_trusted,
                                             q_b_to_mu_nominal=coarse_from_config(self.app.config))
        except CalibrationError as exc:
            self.notify(str(exc), severity="error")
            return
        if self.estimate.scatter_rms_deg > SCATTER_LIMIT_DEG:
            scatter, self.estimate = self.estimate.scatter_rms_deg, None
            self.notify(f"no estimate: the samples scatter {scatter:.1f}° RMS about it (limit {SCATTER_LIMIT_DEG:g}°) "
                        f"— the GX3 was out of its mount in the last {WINDOW_S:.0f} s: hold it still in its "
                        "mount and press e again", severity="warning", timeout=10)
            self.show()
            return
        self.accepted = None
        self.app.session.write_json("/polecal/coarse_align",
                                    {"device": "gx3", "kind": "coarse_align", **self.estimate.to_dict()},
                                    "polecal.CoarseAlign")
        self.show()

    def _in_mount(self, t_mu: np.ndarray, t_b: np.ndarray, rph: np.ndarray) -> np.ndarray:
        """GX3 samples whose rate matches the vehicle's: eq. 1.2 holds only while the GX3 is in its mount."""
        from calib.rates import rates_from_attitude

        t_g, omega_mu = self.app.session.gx3_rates(t_mu[0] - 0.1)
        if len(t_b) < 3 or len(t_g) < 2:
            return np.ones(len(t_mu), bool)
        t_mid, omega_b = rates_from_attitude(t_b, frames.quat_from_rph(*rph.T))
        vehicle = np.interp(t_mu, t_mid, np.linalg.norm(omega_b, axis=1))
        sensor = np.interp(t_mu, t_g, np.linalg.norm(omega_mu, axis=1))
        return np.abs(sensor - vehicle) < RELATIVE_RATE_LIMIT_RADPS

    def action_accept(self) -> None:
        if self.estimate is None:
            self.notify("no estimate to accept: press e first", severity="warning")
            return
        q = [float(x) for x in self.estimate_q()]
        try:
            path = self.app.accept_config(self.app.config.replace("microstrain", mount_q_b_to_mu=q))
        except (PolecalError, OSError) as exc:
            self.notify(f"config not written: {exc}", severity="error")
            return
        self.accepted = path
        self.notify(f"mount written to {path}")
        self.show()
