"""The deck app: one :class:`DeckSession`, a screen per job, keyboard first (footer + help).

Modes: ``devices`` (start), ``axis`` (axis-check wizard), ``coarse`` (coarse alignment),
``fine`` (fine alignment), ``fusion`` (live fusion plots). The logger runs in a thread worker
(:meth:`DeckApp.run_session`), live fusion in the session's fusion thread, solvers in thread
workers; screens poll on timers, so a blocked or unplugged device never blocks the UI. A port-check
line of the logger (a port carrying another device, or nothing, or bytes at the wrong baud) shows on
the Devices screen and, on any other screen, as a notification.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from rich.markup import escape
from textual import work
from textual.app import App
from textual.binding import Binding

from calib.config import Config, to_dict, update_config_file
from polecal.deck.axis_screen import AxisCheckScreen
from polecal.deck.coarse import CoarseScreen
from polecal.deck.devices import DevicesScreen
from polecal.deck.fine import FineScreen
from polecal.deck.fusion_screen import FusionScreen
from polecal.deck.help import HelpScreen
from polecal.deck.session import DeckSession

SCREENS = Binding.Group("screens")
"""The footer shows the screen keys as one group: ``d a c f v screens``."""


class DeckApp(App):
    """``polecal deck``.

    Parameters
    ----------
    session : the devices and log. config : the configuration in force. config_out : file
        that accepted calibrations are written to (the ``--config`` file, or a new one).
    log_on_start : start logging when the app starts.
    """

    CSS_PATH = "deck.tcss"
    TITLE = "polecal deck"
    MODES = {"devices": DevicesScreen, "axis": AxisCheckScreen, "coarse": CoarseScreen, "fine": FineScreen,
             "fusion": FusionScreen}
    BINDINGS = [*(Binding(key, f"switch_mode('{mode}')", label, group=SCREENS) for key, mode, label in (
                    ("d", "devices", "Devices"), ("a", "axis", "Axis check"), ("c", "coarse", "Coarse alignment"),
                    ("f", "fine", "Fine alignment"), ("v", "fusion", "Live fusion"))),
                ("l", "toggle_logging", "Log on/off"), ("question_mark", "help", "Help"), ("q", "quit", "Quit")]

    def __init__(self, session: DeckSession, config: Config, config_out: str | Path, *, log_on_start: bool = True):
        super().__init__()
        self.session = session
        self.config = config
        self.config_out = Path(config_out)
        self.log_on_start = log_on_start
        self._notices_shown = 0

    def on_mount(self) -> None:
        self.switch_mode("devices")
        if self.log_on_start:
            self.run_session()
        self.set_interval(0.5, self.announce_port_checks)

    def announce_port_checks(self) -> None:
        """Each new port-check line as a notification, unless the Devices screen (which lists them) is in view."""
        notices = self.session.notices[self._notices_shown:]
        self._notices_shown += len(notices)
        if isinstance(self.screen, DevicesScreen):
            return
        for note in notices:
            self.notify(escape(note.detail) + ("" if note.good else " — d: Devices"),
                        title=f"{note.device or 'port'}: port check",
                        severity="information" if note.good else "warning", timeout=10)

    @work(thread=True, exclusive=True, group="logger")
    def run_session(self) -> None:
        """Record until logging is switched off (thread worker)."""
        self.session.run()

    def action_toggle_logging(self) -> None:
        if self.session.logging:
            self.session.stop()
            self.notify(f"logging stopped: {self.session.paths[-1]}")
        else:
            self.run_session()
            self.notify("logging started")

    def action_help(self) -> None:
        if not isinstance(self.screen, HelpScreen):
            self.push_screen(HelpScreen())

    def on_unmount(self) -> None:
        self.session.stop()  # however the app ends, the logger thread finalises its log and returns

    async def action_quit(self) -> None:
        self.session.stop()
        await self.workers.wait_for_complete()
        self.exit()

    def start_fusion(self, *, restart: bool = False) -> None:
        """Attach a live fusion feed (full model, the configuration in force) to the session, once
        (``restart``: a fresh filter, e.g. after accepting a new alignment)."""
        if self.session.feed is not None and not restart:
            return
        from fusion.filters import make_filter
        from fusion.live.feed import LiveFeed
        from fusion.model.inputs import Geometry
        from fusion.model.noise import ImuNoise

        cfg = self.config
        bias = cfg.calibration.gyro_bias_radps
        geometry = Geometry.from_config(cfg, **({} if bias is None else {"gyro_bias_radps": bias}))
        tau = cfg.calibration.time_offset_s or 0.0
        live = make_filter("full", geometry, ImuNoise.from_config(cfg), dt=1.0 / cfg.microstrain.sample_rate_hz)
        self.session.fusion_error = None
        self.session.feed = LiveFeed(live, time_map=(lambda t: t + tau) if tau else None)

    def accept_config(self, config: Config) -> Path:
        """Make ``config`` the one in force (also for the live filter, restarted) and write what changed
        into :attr:`config_out`, keeping its comments and layout (:func:`calib.config.update_config_file`);
        return the path."""
        update_config_file(self.config_out, config)
        self.config = dataclasses.replace(config, source=str(self.config_out))  # in force now, from that file
        self.session.write_json("/polecal/config", {**to_dict(config), "source": str(self.config_out)})
        if self.session.feed is not None:
            self.start_fusion(restart=True)  # the live filter uses the new mount and bias from now on
        return self.config_out

