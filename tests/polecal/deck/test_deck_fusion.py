"""The live-fusion screen, driven with Pilot on emulated devices (PHINS Std Bin).

The session's fusion thread filters the live samples; the screen's refresh timer is set to ≥ 5 Hz
and every tick redraws with the newest estimates (ticks counted, not timed: the real rate is
measured by ``python -m bench deck``) while a key press is handled before the next tick or the one after; the ADV-head
velocity and the current (from the emulated Nortek Vector) follow the simulated truth; without an
ADV the current plot says so.
"""

from __future__ import annotations

import asyncio
import re
import time

import numpy as np

from polecal.deck import fusion_screen
from polecal.deck.fusion_screen import FusionScreen
from polecal.mock_devices import MockDevices
from tests.polecal.deck.test_deck_app import wait_for
from tests.polecal.deck.test_deck_fine import stdbin_app, swinging_sim
from tests.screens import screens_dir


def test_live_fusion_screen(tmp_path, monkeypatch):
    screens = str(screens_dir(tmp_path))
    sim = swinging_sim(16.0)
    ticks = []  # per refresh tick: (its monotonic time, samples filtered before it, shown by it, after it, redraws)
    redraw = FusionScreen.redraw

    def counted_redraw(screen):
        feed = screen.app.session.feed
        started, before = time.monotonic(), feed.stats.processed if feed is not None else 0
        redraw(screen)
        shown = re.search(r"(\d+) samples", str(screen.query_one("#fz-state").render()))
        ticks.append((started, before, int(shown.group(1)) if shown else None,
                      feed.stats.processed if feed is not None else 0, screen.redraws))

    monkeypatch.setattr(FusionScreen, "redraw", counted_redraw)

    async def main():
        with MockDevices(sim, phins_protocol="stdbin", with_adv=True) as mock:
            app = stdbin_app(mock, tmp_path)
            async with app.run_test(size=(80, 24)) as pilot:
                await pilot.press("v")
                screen = app.screen
                await wait_for(pilot, lambda: app.session.feed is not None and len(app.session.feed.estimates) > 400,
                               12.0, "live estimates")
                timers = [t for t in screen._timers if getattr(t._callback, "__func__", None) is counted_redraw]
                first_tick = len(ticks)
                await pilot.pause(2.0)
                window = ticks[first_tick:]
                key_ticks = []  # refresh ticks that ran between a key press and its action
                for _ in range(4):
                    start = time.monotonic()
                    await pilot.press("p")
                    key_ticks.append(sum(start <= tick[0] < screen.key_handled_s for tick in ticks))
                assert not screen.paused
                await pilot.pause(0.4)
                app.save_screenshot("fusion.svg", screens)
                current = str(screen.query_one("#fz-current").render())
                state = str(screen.query_one("#fz-state").render())
                await pilot.press("q")
            return app.session.feed, timers, window, key_ticks, current, state, mock.devices["gx3"].host_time_of(0.0)

    feed, timers, window, key_ticks, current, state, host_of_sim_zero = asyncio.run(main())
    assert fusion_screen.REFRESH_S <= 0.2
    assert [t._interval for t in timers] == [fusion_screen.REFRESH_S]  # one refresh timer, at ≥ 5 Hz
    assert len(window) >= 3, window
    assert [tick[4] for tick in window] == list(range(window[0][4], window[0][4] + len(window)))  # every tick redraws
    assert all(before <= shown <= after for _, before, shown, after, _ in window), window  # ...the newest data
    assert len({tick[2] for tick in window}) >= 2, window  # which moves on from tick to tick
    assert max(key_ticks) <= 2, key_ticks  # a key's action runs between redraws, not after a backlog of them
    assert "ADV" not in current  # it plots the current
    assert "converg" in state
    stats = feed.stats.summary()
    assert stats["processed"] > 400 and stats["dropped"] < 0.05 * stats["processed"], stats  # (cost: test_live_feed)
    est = list(feed.estimates)
    t = np.array([e.t_s for e in est])
    # the session's times are disciplined host times; the truth is on the simulator's clock
    v = np.array([e.v_adv_ned_mps for e in est])
    truth = np.column_stack([np.interp(t - host_of_sim_zero, sim.truth["t_s"], sim.truth["v_adv_ned_mps"][:, i])
                             for i in range(3)])
    late = t > t[0] + 6.0
    assert np.median(np.abs(v - truth)[late]) < 0.02  # m/s
    currents = list(feed.currents)
    assert len(currents) > 100  # 16 Hz ADV
    tc = np.array([c.t_s for c in currents])
    c = np.array([c.current_ned_mps for c in currents])
    c_true = np.column_stack([np.interp(tc - host_of_sim_zero, sim.truth["t_s"], sim.truth["current_ned_mps"][:, i])
                              for i in range(3)])
    assert np.median(np.abs(c - c_true)[tc > tc[0] + 4.0]) < 0.03  # m/s (ADV and PHINS clocks only disciplined)


def test_current_plot_says_no_adv_without_one(tmp_path):
    sim = swinging_sim(6.0)

    async def main():
        with MockDevices(sim, phins_protocol="stdbin") as mock:
            app = stdbin_app(mock, tmp_path)
            async with app.run_test(size=(80, 24)) as pilot:
                await pilot.press("v")
                screen = app.screen
                await wait_for(pilot, lambda: app.session.feed is not None and len(app.session.feed.estimates) > 50,
                               8.0, "live estimates")
                await pilot.pause(0.3)
                current = str(screen.query_one("#fz-current").render())
                await pilot.press("q")
            return current

    assert "no ADV" in asyncio.run(main())



def test_deck_command_takes_an_adv_port(tmp_path):
    from polecal.cli import build_parser
    from polecal.commands.deck import build_app

    args = build_parser().parse_args(["deck", "--gx3", "/dev/null-gx3", "--phins", "/dev/null-phins", "--adv",
                                      "/dev/null-adv", "--adv-coord", "xyz", "--out", str(tmp_path / "d.mcap")])
    app = build_app(args, gx3=args.gx3, phins=args.phins, adv=args.adv)
    adv = next(s for s in app.session.specs if s.kind == "adv")
    assert adv.url == "/dev/null-adv" and adv.options["coord_system"] == "xyz"
    assert app.session.has_adv


def test_the_nis_plot_is_judged_against_the_monitored_innovations_degrees_of_freedom():
    """The live NIS is that of the 2 gyro-innovation components across the pole (fusion.product.quality.NIS_DOF):
    its 95 % bound is χ²₂'s 5.99 (scipy-independent: −2 ln 0.05), not χ²₃'s 7.81."""
    import math

    import pytest

    from fusion.product.quality import NIS_DOF
    from polecal.deck.fusion_screen import NIS_95, PLOTS

    assert NIS_DOF == 2
    assert NIS_95 == pytest.approx(-2.0 * math.log(0.05), rel=1e-9)
    assert dict(PLOTS)["fz-nis"] == "NIS (2 ok, 6.0 95%)"
