"""The deck app: one :class:`DeckSession`, a screen per job, keyboard first (footer + help).

Modes: ``devices`` (start), ``axis`` (axis-check wizard), ``coarse`` (coarse alignment).
The logger runs in a thread worker (:meth:`DeckApp.run_session`); screens poll the session
on timers, so a blocked or unplugged device never blocks the UI.
"""

from __future__ import annotations

from pathlib import Path

from textual import work
from textual.app import App

from calib.config import Config, dump_config, to_dict
from polecal.deck.axis_screen import AxisCheckScreen
from polecal.deck.coarse import CoarseScreen
from polecal.deck.devices import DevicesScreen
from polecal.deck.help import HelpScreen
from polecal.deck.session import DeckSession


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
    MODES = {"devices": DevicesScreen, "axis": AxisCheckScreen, "coarse": CoarseScreen}
    BINDINGS = [("d", "switch_mode('devices')", "Devices"), ("a", "switch_mode('axis')", "Axis check"),
                ("c", "switch_mode('coarse')", "Coarse"), ("l", "toggle_logging", "Log on/off"),
                ("question_mark", "help", "Help"), ("q", "quit", "Quit")]

    def __init__(self, session: DeckSession, config: Config, config_out: str | Path, *, log_on_start: bool = True):
        super().__init__()
        self.session = session
        self.config = config
        self.config_out = Path(config_out)
        self.log_on_start = log_on_start

    def on_mount(self) -> None:
        self.switch_mode("devices")
        if self.log_on_start:
            self.run_session()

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

    def accept_config(self, config: Config) -> Path:
        """Make ``config`` the one in force and write it to :attr:`config_out`; return the path."""
        self.config_out.write_text(dump_config(config))
        self.config = config
        self.session.write_json("/polecal/config", {**to_dict(config), "source": str(self.config_out)})
        return self.config_out

