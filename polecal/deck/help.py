"""The help screen: every key of the deck, per screen (a modal; Escape or ? closes it)."""

from __future__ import annotations

from textual.app import ComposeResult
from textual.containers import VerticalScroll
from textual.screen import ModalScreen
from textual.widgets import Static

HELP_TEXT = """\
[b]polecal deck[/b] — keyboard first; the footer shows the keys of the screen
in view (↑ ↓ scroll this help).

[b]Everywhere[/b]
  d Devices  a Axis check  c Coarse  f Fine alignment  v Live fusion
  l  start / stop logging (each start writes a new MCAP log)
  ?  this help        q  quit (the log is finalised)

[b]Devices[/b]
  r  reconnect the selected device now (reopen, re-configure)
  ↑ ↓  select a device. Red: disconnected (it reconnects by itself
  when it returns), or no valid frame — WRONG DEVICE, WRONG BAUD?,
  NO BYTE, NO FRAME: the ID column says what is on the port, the
  lines below the tables the likely cause and the fix.
  Link table: state, protocol, reconnects, ID; stream table: rate,
  samples, bad checksums, skipped bytes, clock.

[b]Axis check[/b]
  Follow the prompt: each step is detected when the rotation out and
  back is done; turns made before the prompt do not count. PASS, FAIL
  (an axis reads wrong) or INCOMPLETE (turns not as prompted: retry).
  ↑ ↓  select a step   r  retry the selected step
  s  save summary (log + report). Turns the vehicle makes (PHINS) are
  not steps. With --mock the simulated hand turns begin 10 s after
  the start, in the prompts' order: open this screen within 10 s.

[b]Coarse alignment[/b]
  e  estimate the mount from the two AHRS (GX3 orientation vs PHINS)
  h  toggle: use the GX3 heading, or roll/pitch only
  enter  accept the estimate into the config file

[b]Fine alignment[/b]  move the vehicle about all axes while the bar fills
  b  begin collecting again   s  solve (polecal align fine on the log)
  t  toggle time-offset/skew estimation   enter  accept into the config

[b]Live fusion[/b]  Δv, ADV-head velocity, current, NIS and biases
  r  restart the filter (after accepting an alignment)   p  pause plots
"""


class HelpScreen(ModalScreen):
    """Key reference."""

    BINDINGS = [("escape", "app.pop_screen", "Close"), ("question_mark", "app.pop_screen", "Close")]

    def compose(self) -> ComposeResult:
        with VerticalScroll(id="help"):
            yield Static(HELP_TEXT)

    def on_mount(self) -> None:
        self.query_one("#help").focus()  # ↑ ↓ scroll the help at once
