"""The deck names a mis-cabled port as ``polecal log`` does (issue 13), driven with textual's Pilot.

The GX3 and PHINS emulators (polecal.mock_devices, fed by the truth simulator) run on
pseudo-terminals and the deck is started with their ports swapped: the real logger's port check
must put its finding on screen — as a notification on another screen, then in the Devices screen's
link table and notice lines, readable whole at 80×24 and 120×40 — within 10 s of the start.
"""

from __future__ import annotations

import asyncio
import time

import pytest
from rich.text import Text

from acq.record.device_setup import device_specs
from calib.config import load_config, to_dict
from fusion.sim import simulate
from polecal.deck.app import DeckApp
from polecal.deck.session import DeckSession, PortNotice
from polecal.mock_devices import MockDevices

pytestmark = pytest.mark.timeout(60)

SWAPPED = "are --gx3 and --phins swapped?"


def rendered_text(app) -> str:
    """The screen as the terminal shows it (toasts included), one line per row."""
    return "\n".join(strip.text for strip in app.screen._compositor.render_strips())


def toasts_text(app) -> str:
    """The notifications on screen, as the terminal shows them."""
    lines = rendered_text(app).splitlines()
    return "\n".join(line[t.content_region.x:t.content_region.right] for t in app.screen.query("Toast")
                     for line in lines[t.content_region.y:t.content_region.bottom])


def flat(text: str) -> str:
    """``text`` with every run of whitespace (line wraps, padding) as one space."""
    return " ".join(text.split())


def cells_shown_whole(app, table_id: str) -> list[str]:
    """Cells of the table that no rendered line shows whole, with their row ([] when all show)."""
    lines = rendered_text(app).splitlines()
    table = app.screen.query_one(f"#{table_id}")
    gone = []
    for row_key in table.rows:
        cells = [Text.from_markup(str(v)).plain for v in table.get_row(row_key)]
        if not any(all(c in line for c in cells) for line in lines):
            gone.append(str(cells))
    return gone


def swapped_app(mock: MockDevices, tmp_path) -> DeckApp:
    """The deck with the GX3's port given as the PHINS and the PHINS's as the GX3."""
    config = load_config()
    specs = device_specs(gx3=mock.paths["phins"], phins=[mock.paths["gx3"]], gx3_baud=115200, phins_baud=115200,
                         gx3_protocol="gx3", phins_protocol="nmea", configure=True, gx3_rate_hz=100.0)
    session = DeckSession(specs, tmp_path / "deck.mcap", config=to_dict(config))
    return DeckApp(session, config, tmp_path / "deck.toml")


def test_swapped_ports_are_named_on_screen_within_10_s(tmp_path):
    sim = simulate("deck", 20.0, 3)

    async def main():
        with MockDevices(sim) as mock:
            app = swapped_app(mock, tmp_path)
            async with app.run_test(size=(80, 24), notifications=True) as pilot:
                start = time.monotonic()
                await pilot.press("c")  # away from the Devices screen: the finding comes as a notification
                while SWAPPED not in flat(toasts_text(app)):
                    assert time.monotonic() - start < 10.0, f"no port-check finding within 10 s:\n{rendered_text(app)}"
                    await pilot.pause(0.2)
                toast = flat(toasts_text(app))
                await pilot.press("d")
                while "NO BYTE" not in rendered_text(app):  # the PHINS port's check ends 5 s after opening
                    assert time.monotonic() - start < 10.0, f"no finding on the PHINS port:\n{rendered_text(app)}"
                    await pilot.pause(0.2)
                app.clear_notifications()  # the toast (checked above) would cover the notice lines on 80×24
                await pilot.pause(0.6)
                small = rendered_text(app), cells_shown_whole(app, "devices"), app.screen.query_one("#devices")
                await pilot.resize_terminal(120, 40)
                await pilot.pause(0.6)
                large = rendered_text(app), cells_shown_whole(app, "devices")
                await pilot.press("a")  # the axis check waits for GX3 samples, and says why none come
                await pilot.pause(0.5)
                axis = flat(rendered_text(app))
                await pilot.press("f")  # the fine alignment likewise, though logging is on
                await pilot.pause(0.5)
                fine = flat(rendered_text(app))
                await pilot.press("q")
            return mock.paths, toast, small, large, (axis, fine), app.session.written()

    paths, toast, (text, gone, table), (text_large, gone_large), (axis, fine), written = asyncio.run(main())
    gx3_port, phins_port = paths["gx3"], paths["phins"]  # where the devices really are
    assert "gx3: port check" in toast and "PHINS NMEA ($HEHDT" in toast and "— d: Devices" in toast
    # Devices screen, 80×24: the link table says what is on each port, the notice lines why and the fix.
    assert max(len(line.rstrip()) for line in text.splitlines()) <= 80
    assert gone == [], gone
    assert "WRONG DEVICE" in str(table.get_cell("gx3", "state"))
    assert "PHINS NMEA" in str(table.get_cell("gx3", "ID / firmware"))
    assert "NO BYTE" in str(table.get_cell("phins", "state"))
    notes = flat(text)
    assert f"--gx3 {phins_port}: PHINS NMEA ($HEHDT" in notes and f"not the GX3 — {SWAPPED}" in notes
    assert f"restart with --gx3 {gx3_port} --phins {phins_port}" in notes
    assert f"--phins {gx3_port}: no byte has come — the PHINS is on --gx3 {phins_port}" in notes
    assert gone_large == [], gone_large
    assert f"not the GX3 — {SWAPPED}" in flat(text_large)
    for screen in (axis, fine):
        assert "waiting for GX3 samples — its port carries PHINS NMEA" in screen and "see Devices (d)" in screen
    # On quit: the log was written, and names both devices as never having given a valid frame.
    assert any("gx3: NO VALID FRAME" in line and "PHINS NMEA" in line for line in written)
    assert any("phins: NO VALID FRAME" in line for line in written)


def test_a_notice_is_filed_under_its_device_and_gives_the_deck_options():
    specs = device_specs(gx3="/dev/ttyUSB1", phins=["/dev/ttyUSB10", "/dev/ttyUSB1x"], gx3_baud=115200,
                         phins_baud=115200, gx3_protocol="gx3", phins_protocol="nmea", configure=True,
                         gx3_rate_hz=100.0)
    session = DeckSession(specs, "unused.mcap")
    session._on_notice("--phins /dev/ttyUSB1x: no byte has come — is the PHINS powered and cabled to this port?",
                       None)
    session._on_notice("--gx3 /dev/ttyUSB1: PHINS NMEA is on this port, not the GX3 — are --gx3 and --phins "
                       "swapped?", {"--gx3": "/dev/ttyUSB10", "--phins": "/dev/ttyUSB1"})
    notes = session.port_notes()
    assert sorted(notes) == ["gx3", "phins2"]
    assert notes["gx3"].fix_text() == "restart with --gx3 /dev/ttyUSB10 --phins /dev/ttyUSB1"
    assert notes["phins2"].fix_text() == ""
    assert (PortNotice("gx3", "…", {"--gx3": None, "--adv": "/dev/ttyUSB1"}).fix_text()
            == "restart with --adv /dev/ttyUSB1 and without --gx3")
