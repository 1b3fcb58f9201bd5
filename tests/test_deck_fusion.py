"""The live-fusion screen, driven with Pilot on emulated devices (PHINS Std Bin).

The session's fusion thread filters the live samples; the screen redraws its plots at ≥ 5 Hz
while key presses are still handled at once; the ADV-head velocity and the current (from the
emulated Nortek Vector) follow the simulated truth; without an ADV the current plot says so.
"""

from __future__ import annotations

import asyncio
import time

import numpy as np

from polecal.mock_devices import MockDevices
from tests.test_deck_app import SCREENS, wait_for
from tests.test_deck_fine import stdbin_app, swinging_sim


def test_live_fusion_screen(tmp_path):
    SCREENS.mkdir(parents=True, exist_ok=True)
    sim = swinging_sim(16.0)

    async def main():
        with MockDevices(sim, phins_protocol="stdbin", with_adv=True) as mock:
            app = stdbin_app(mock, tmp_path)
            async with app.run_test(size=(80, 24)) as pilot:
                await pilot.press("v")
                screen = app.screen
                await wait_for(pilot, lambda: app.session.feed is not None and len(app.session.feed.estimates) > 400,
                               12.0, "live estimates")
                n0, t0 = screen.redraws, time.monotonic()
                await pilot.pause(2.0)
                rate_hz = (screen.redraws - n0) / (time.monotonic() - t0)
                key_s = []
                for _ in range(4):
                    start = time.monotonic()
                    await pilot.press("p")
                    key_s.append(screen.key_handled_s - start)
                assert not screen.paused
                await pilot.pause(0.4)
                app.save_screenshot("fusion.svg", str(SCREENS))
                current = str(screen.query_one("#fz-current").render())
                state = str(screen.query_one("#fz-state").render())
                await pilot.press("q")
            return app.session.feed, rate_hz, key_s, current, state, mock.devices["gx3"].host_time_of(0.0)

    feed, rate_hz, key_s, current, state, host_of_sim_zero = asyncio.run(main())
    assert rate_hz >= 5.0, rate_hz
    assert max(key_s) < 0.15, key_s  # a key's action runs between redraws, not after a backlog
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
    """The live NIS is that of the 2 gyro-innovation components across the pole (fusion.quality.NIS_DOF):
    its 95 % bound is χ²₂'s 5.99 (scipy-independent: −2 ln 0.05), not χ²₃'s 7.81."""
    import math

    import pytest

    from fusion.quality import NIS_DOF
    from polecal.deck.fusion_screen import NIS_95, PLOTS

    assert NIS_DOF == 2
    assert NIS_95 == pytest.approx(-2.0 * math.log(0.05), rel=1e-9)
    assert dict(PLOTS)["fz-nis"] == "NIS (2 ok, 6.0 95%)"
