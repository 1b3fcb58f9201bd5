"""The deck UI driven with textual's Pilot against emulated devices on pseudo-terminals.

Each test runs the real logger on the GX3/PHINS emulators (``deck`` scenario of the truth
simulator, at 1× wall time) and saves its screens as SVG (into tmp_path; ``python -m tests.screens``
writes them into docs/screens/).
"""

from __future__ import annotations

import asyncio
import dataclasses
import time
from pathlib import Path

import numpy as np

from acq.record.device_setup import device_specs
from calib.coarse_align import angle_between_deg
from calib.config import load_config, to_dict
from fusion.sim import simulate
from polecal.deck.app import DeckApp
from polecal.deck.session import DeckSession
from polecal.mock_devices import MockDevices
from tests.screens import screens_dir

# fast hand rotations so the six steps fit in ~40 s: 60° at 3 rad/s peak (0.8 s each way)
FAST_HAND = {"hand_angle_rad": np.radians(60.0), "hand_peak_rate_radps": 3.0}


def _trimmed(samples, t_start: float):
    """``samples`` (ImuSamples / NavSamples) from ``t_start`` on: the scenario's 10 s rest shortened."""
    keep = samples.t_s >= t_start
    n = len(samples.t_s)
    changes = {f.name: getattr(samples, f.name)[keep] for f in dataclasses.fields(samples)
               if isinstance(getattr(samples, f.name), np.ndarray) and len(getattr(samples, f.name)) == n}
    return dataclasses.replace(samples, **changes)


def deck_sim(duration_s: float, *, negate_y: bool = False, rest_s: float = 4.0):
    sim = simulate("deck", duration_s, 3, **FAST_HAND)
    t_start = float(sim.gx3.t_s[0]) + 10.0 - rest_s
    gx3 = _trimmed(sim.gx3, t_start)
    if negate_y:
        gx3 = dataclasses.replace(gx3, gyro_radps=gx3.gyro_radps * [1.0, -1.0, 1.0])
    return dataclasses.replace(sim, gx3=gx3, gx3_clean=_trimmed(sim.gx3_clean, t_start),
                               phins=_trimmed(sim.phins, t_start))


def make_app(mock: MockDevices, tmp_path: Path) -> DeckApp:
    config = load_config()
    specs = device_specs(gx3=mock.paths["gx3"], phins=[mock.paths["phins"]], gx3_baud=115200,
                         phins_baud=115200, gx3_protocol="gx3", phins_protocol="nmea", configure=True,
                         gx3_rate_hz=100.0)
    session = DeckSession(specs, tmp_path / "deck.mcap", config=to_dict(config))
    return DeckApp(session, config, tmp_path / "deck.toml")


async def wait_for(pilot, condition, timeout_s: float, what: str) -> None:
    """Let the app run until ``condition()`` holds; fail naming ``what`` after ``timeout_s``."""
    end = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < end, f"timed out waiting for {what}"
        await pilot.pause(0.2)


def _status(app, name):
    return next((s for s in app.session.statuses() if s.name == name), None)


def test_devices_unplug_help_and_coarse(tmp_path):
    screens = str(screens_dir(tmp_path))
    sim = deck_sim(40.0, rest_s=10.0)

    async def main():
        with MockDevices(sim) as mock:
            app = make_app(mock, tmp_path)
            async with app.run_test(size=(80, 24)) as pilot:
                await wait_for(pilot, lambda: (s := _status(app, "gx3")) is not None and s.connected
                               and s.samples > 100 and (p := _status(app, "phins")) is not None
                               and p.samples > 10, 10.0, "both devices streaming")
                await pilot.pause(0.6)
                assert "connected" in str(app.screen.query_one("#devices").get_cell("gx3", "state"))
                app.save_screenshot("devices.svg", screens)
                # coarse alignment while the GX3 rests in its mount (the hand rotations start at 10 s)
                await pilot.press("c", "e")
                await pilot.pause(0.3)
                screen = app.screen
                assert screen.estimate is not None, "no coarse estimate"
                app.save_screenshot("coarse.svg", screens)
                assert "(packaged defaults)" in str(screen.query_one("#coarse").render())
                await pilot.press("enter")
                await pilot.pause(0.2)
                mount_label = str(screen.query_one("#coarse").render())
                await pilot.press("d")
                await pilot.pause(0.2)
                await pilot.press("question_mark")
                await pilot.pause(0.2)
                assert type(app.screen).__name__ == "HelpScreen"
                app.save_screenshot("help.svg", screens)
                await pilot.press("escape")

                mock.devices["gx3"].unplug()  # mid-session: status turns red, the UI keeps running
                await wait_for(pilot, lambda: not _status(app, "gx3").connected, 5.0, "gx3 disconnected")
                await pilot.pause(0.6)
                assert app.screen.has_class("device-down")
                assert "DISCONNECTED" in str(app.screen.query_one("#devices").get_cell("gx3", "state"))
                assert _status(app, "phins").connected
                app.save_screenshot("devices_unplugged.svg", screens)
                mock.devices["gx3"].replug()
                await pilot.press("r")
                await wait_for(pilot, lambda: _status(app, "gx3").connected, 8.0, "gx3 reconnected")
                assert _status(app, "gx3").reconnects >= 1
                n = _status(app, "gx3").samples
                await wait_for(pilot, lambda: _status(app, "gx3").samples > n + 50, 5.0, "gx3 samples again")
                await pilot.pause(0.6)
                assert not app.screen.has_class("device-down")

                await pilot.press("q")
            accepted = load_config(tmp_path / "deck.toml")
            return screen.estimate, accepted, app.session.paths, mount_label, app.session.written()

    estimate, accepted, paths, mount_label, written = asyncio.run(main())
    assert f"(from {tmp_path / 'deck.toml'})" in mount_label and "defaults" not in mount_label
    assert written[0].startswith(f"log: {paths[0]}") and any("gx3:" in line and " samples" in line for line in written)
    # the emulated vehicle is still: the AHRS mount equals the simulated true mount to ~0.5°
    assert np.allclose(np.abs(np.dot(accepted.microstrain.mount_q_b_to_mu, estimate.q_b_to_mu)), 1.0, atol=1e-6)
    assert angle_between_deg(sim.params.q_b_to_mu_true, estimate.q_b_to_mu) < 1.0
    assert paths and paths[0].exists() and paths[0].stat().st_size > 10_000


def held_turned(app, look_back_s: float) -> bool:
    """A fast GX3 turn (> 1 rad/s) within the last ``look_back_s`` seconds, the rate quiet (< 0.2 rad/s) now."""
    now = app.session.now_s()
    t, omega = app.session.gx3_rates(None if now is None else now - look_back_s)
    rate = np.linalg.norm(omega, axis=1)
    return len(t) > 50 and rate.max() > 1.0 and rate[-10:].max() < 0.2


def test_coarse_refuses_an_estimate_while_the_gx3_is_held_turned(tmp_path):
    """Pressed while the technician holds the GX3 turned 60° out of its mount (after 4 s in it): the
    window mixes two mounts, so the screen refuses, names the cause and writes nothing."""
    sim = deck_sim(20.0)

    async def main():
        with MockDevices(sim) as mock:
            app = make_app(mock, tmp_path)
            async with app.run_test(size=(80, 24), notifications=True) as pilot:
                await wait_for(pilot, lambda: held_turned(app, 1.0), 15.0, "the GX3 held turned")
                await pilot.press("c", "e")
                await pilot.pause(0.3)
                screen = app.screen
                shown = str(screen.query_one("#coarse").render())
                notes = [n.message for n in app._notifications]
                await pilot.press("enter")
                await pilot.pause(0.2)
                await pilot.press("q")
            return screen.estimate, shown, notes

    estimate, shown, notes = asyncio.run(main())
    assert estimate is None and "press e to estimate" in shown
    assert any("the GX3 was out of its mount" in n and "scatter" in n for n in notes), notes
    assert not (tmp_path / "deck.toml").exists()


def test_a_session_that_never_logged_says_so(tmp_path):
    specs = device_specs(gx3="/dev/null-gx3", phins=["/dev/null-phins"], gx3_baud=115200, phins_baud=115200,
                         gx3_protocol="gx3", phins_protocol="nmea", configure=True, gx3_rate_hz=100.0)
    session = DeckSession(specs, tmp_path / "deck.mcap", config=to_dict(load_config()))
    assert session.written() == ["no log written"]
    session.paths.append(tmp_path / "deck.mcap")  # a run that failed before creating its file
    assert session.written() == ["no log written"]


def rendered_lines(app) -> list[str]:
    """The screen's text as the terminal shows it, one string per row."""
    return [strip.text for strip in app.screen._compositor.render_strips()]


def test_devices_tables_show_every_word_and_column(tmp_path):
    """At 80×24 and 120×40 every header and every cell of both device tables shows whole."""
    from rich.text import Text

    sim = deck_sim(30.0, rest_s=10.0)

    def missing(app) -> list[str]:
        lines = rendered_lines(app)
        screen_text = "\n".join(lines)
        gone = []
        for table in app.screen.query("DataTable"):
            header = next((line for line in lines if all(c.label.plain in line for c in table.columns.values())), None)
            if header is None:
                gone.append(f"{table.id} header")
            for row_key in table.rows:
                cells = [Text.from_markup(str(v)).plain for v in table.get_row(row_key)]
                if not any(all(c in line for c in cells) for line in lines):
                    gone.append(f"{table.id} row {cells}")
        for word in ("connected", "DISCONNECTED", "locked", "3DM-GX3-25", "nmea"):
            if word not in screen_text:
                gone.append(word)
        return gone

    async def main():
        with MockDevices(sim) as mock:
            app = make_app(mock, tmp_path)
            async with app.run_test(size=(80, 24)) as pilot:
                await wait_for(pilot, lambda: (s := _status(app, "gx3")) is not None and s.clock_state == "locked"
                               and _status(app, "phins").clock_state == "locked", 20.0, "both clocks locked")
                mock.devices["gx3"].unplug()
                await wait_for(pilot, lambda: not _status(app, "gx3").connected, 5.0, "gx3 disconnected")
                await pilot.pause(0.6)
                small = missing(app), max(len(line.rstrip()) for line in rendered_lines(app))
                await pilot.resize_terminal(120, 40)
                await pilot.pause(0.6)
                large = missing(app)
                await pilot.press("q")
            return small, large

    (small, width), large = asyncio.run(main())
    assert small == [] and width <= 80, small
    assert large == [], large


def _repeated(samples, before, again, shift_s: float):
    """``samples`` (ImuSamples) where ``before``, then where ``again`` ``shift_s`` later; the GX3 timer runs on."""
    n = len(samples.t_s)
    changes = {f.name: np.concatenate([getattr(samples, f.name)[before], getattr(samples, f.name)[again]])
               for f in dataclasses.fields(samples)
               if isinstance(getattr(samples, f.name), np.ndarray) and len(getattr(samples, f.name)) == n}
    k = int(before.sum())
    changes["t_s"][k:] += shift_s
    step = np.int64(samples.ticks[1]) - np.int64(samples.ticks[0])
    changes["ticks"][k:] = ((np.int64(samples.ticks[before][-1]) + step * np.arange(1, int(again.sum()) + 1))
                            % 2**32).astype(samples.ticks.dtype)
    return dataclasses.replace(samples, **changes)


def late_wizard_sim():
    """The technician turns the GX3 about +X and back before opening the wizard, then does the six
    prompted turns: the first turn's samples, then the deck scenario's hand turns from their rest."""
    sim = deck_sim(72.0)
    hand = sim.truth["segment_kind"] == "hand"
    (first_start, _), (_, first_back_end) = sim.truth["segment_t_s"][hand][:2]
    t = sim.gx3.t_s
    before, again = t < first_back_end + 2.0, t >= first_start - 3.0
    shift = t[before][-1] + (t[1] - t[0]) - t[again][0]
    return dataclasses.replace(sim, gx3=_repeated(sim.gx3, before, again, shift),
                               gx3_clean=_repeated(sim.gx3_clean, before, again, shift))


def run_wizard(tmp_path: Path, *, negate_y: bool, screenshot: str | None, late: bool = False):
    """Drive the axis-check wizard through all six steps; return (result, report text, prompts seen).
    ``late``: opened while the GX3 is held turned after an unprompted +X turn (:func:`late_wizard_sim`)."""
    sim = late_wizard_sim() if late else deck_sim(56.0, negate_y=negate_y)

    async def main():
        with MockDevices(sim) as mock:
            app = make_app(mock, tmp_path)
            async with app.run_test(size=(80, 24)) as pilot:
                if late:
                    await wait_for(pilot, lambda: held_turned(app, 1.5), 15.0, "the unprompted +X turn")
                await pilot.press("a")
                await wait_for(pilot, lambda: app.session.now_s() is not None, 10.0, "GX3 samples")
                screen = app.screen
                prompts = set()

                def finished():
                    prompts.add(str(screen.query_one("#prompt").render()))
                    return screen.wizard.result is not None and screen.saved

                await wait_for(pilot, finished, 55.0, "all six axis-check steps")
                await pilot.pause(0.3)
                if screenshot:
                    app.save_screenshot(screenshot, str(screens_dir(tmp_path)))
                await pilot.press("q")
            report = (tmp_path / "deck.mcap.axis_check.txt").read_text()
            return screen.wizard, report, prompts

    return asyncio.run(main())


def test_axis_wizard_opened_late_passes_a_correct_sensor(tmp_path):
    """Opened late, with the sensor held turned: only the prompted turns are judged."""
    wizard, report, prompts = run_wizard(tmp_path, negate_y=False, screenshot="axis_check.svg", late=True)
    assert all(s.rotation_s > wizard.t0_s for s in wizard.steps)
    assert [s.label for s in wizard.steps] == ["+X", "-X", "+Y", "-Y", "+Z", "-Z"]
    assert all(s.done for s in wizard.steps)
    assert any("rotate the sensor about +X" in p for p in prompts)
    assert any("about −Z" in p for p in prompts)
    assert wizard.result.passed, wizard.result.summary_text()
    assert all(v.ok for v in wizard.result.axes.values())
    assert wizard.result.summary_text() in report


def test_axis_wizard_names_a_negated_y_axis(tmp_path):
    wizard, report, _ = run_wizard(tmp_path, negate_y=True, screenshot=None)
    result = wizard.result
    assert not result.passed
    assert result.axes["X"].ok and result.axes["Z"].ok
    assert not result.axes["Y"].ok
    assert "negated" in result.axes["Y"].message.lower()
    assert result.axes["Y"].message in report
