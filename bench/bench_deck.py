"""Deck live-fusion screen: the redraw rate it reaches on emulated devices (issue 13).

The deck app (textual, run headless by its test pilot at 80×24) on the GX3 / Std Bin PHINS /
Nortek emulators of the ``deck`` scenario's mixed swings (tests/test_deck_fine.swinging_sim)
shows its live-fusion screen; once the filter has 400 estimates, its refresh ticks are counted
for ``MEASURE_S`` of wall time. Each redraw's own time is measured too. Baseline, in the same
process and for the same time: a bare textual screen with the same timer interval whose tick
does nothing — the rate the event loop gives a timer on this machine at this load. Target: the
live screen ≥ 5 Hz. ``--quick``: 3 s of ticks instead of ``MEASURE_S``.
"""

from __future__ import annotations

import asyncio
import os
import statistics
import tempfile
import time
from pathlib import Path

from textual.app import App
from textual.screen import Screen

from bench.common import Report, Result
from polecal.deck import fusion_screen
from polecal.deck.fusion_screen import FusionScreen
from polecal.mock_devices import MockDevices
from tests.polecal.deck.test_deck_app import wait_for
from tests.polecal.deck.test_deck_fine import stdbin_app, swinging_sim

MEASURE_S = 10.0
TARGET_HZ = 5.0


def live_screen_rate(measure_s: float) -> tuple[float, list[float]]:
    """(ticks per second of the live-fusion screen, each redraw's wall time in s) over ``measure_s``."""
    redraw, durations, ticks = FusionScreen.redraw, [], []

    def timed_redraw(screen):
        start = time.perf_counter()
        redraw(screen)
        durations.append(time.perf_counter() - start)
        ticks.append(start)

    FusionScreen.redraw = timed_redraw
    try:
        with tempfile.TemporaryDirectory() as tmp:
            sim = swinging_sim(measure_s + 14.0)

            async def main():
                with MockDevices(sim, phins_protocol="stdbin", with_adv=True) as mock:
                    app = stdbin_app(mock, Path(tmp))
                    async with app.run_test(size=(80, 24)) as pilot:
                        await pilot.press("v")
                        await wait_for(pilot, lambda: app.session.feed is not None
                                       and len(app.session.feed.estimates) > 400, 20.0, "live estimates")
                        first = len(ticks)
                        await pilot.pause(measure_s)
                        await pilot.press("q")
                    return first

            first = asyncio.run(main())
    finally:
        FusionScreen.redraw = redraw
    window = ticks[first:]
    return (len(window) - 1) / (window[-1] - window[0]), durations[first:]


class _IdleScreen(Screen):
    def __init__(self, ticks: list[float]):
        super().__init__()
        self.ticks = ticks

    def on_mount(self) -> None:
        self.set_interval(fusion_screen.REFRESH_S, lambda: self.ticks.append(time.perf_counter()))


class _IdleApp(App):
    def __init__(self, ticks: list[float]):
        super().__init__()
        self.ticks = ticks

    def on_mount(self) -> None:
        self.push_screen(_IdleScreen(self.ticks))


def idle_timer_rate(measure_s: float) -> float:
    """Ticks per second of a do-nothing timer at REFRESH_S in a bare textual app (the baseline)."""
    ticks: list[float] = []

    async def main():
        app = _IdleApp(ticks)
        async with app.run_test(size=(80, 24)) as pilot:
            await pilot.pause(measure_s)

    asyncio.run(main())
    return (len(ticks) - 1) / (ticks[-1] - ticks[0])


def markdown(rate_hz: float, durations: list[float], idle_hz: float, measure_s: float) -> str:
    durations_ms = sorted(1e3 * d for d in durations)
    p95 = durations_ms[int(0.95 * (len(durations_ms) - 1))]
    load = os.getloadavg()[0]
    return "\n".join([
        f"Refresh ticks counted over {measure_s:.0f} s once the filter runs; baseline: a do-nothing timer at the "
        f"same interval ({fusion_screen.REFRESH_S} s) in a bare textual app, same process, same time.", "",
        "| measured | live screen | baseline (idle timer) | target |", "|---|---|---|---|",
        f"| refresh rate | {rate_hz:.2f} Hz | {idle_hz:.2f} Hz | ≥ {TARGET_HZ:.0f} Hz "
        f"({'met' if rate_hz >= TARGET_HZ else 'NOT met'}) |",
        f"| one redraw (median / p95) | {statistics.median(durations_ms):.1f} / {p95:.1f} ms | — | — |", "",
        f"Load average at the end: {load:.1f} (2 cores).", ""])


def run(quick: bool = False) -> Report:
    measure_s = 3.0 if quick else MEASURE_S
    rate_hz, durations = live_screen_rate(measure_s)
    idle_hz = idle_timer_rate(measure_s)
    results = [Result("deck live-fusion screen refresh", rate_hz, "Hz", baseline=idle_hz,
                      target=f"≥ {TARGET_HZ:.0f} Hz",
                      note=f"median redraw {1e3 * statistics.median(durations):.1f} ms; baseline = idle timer")]
    return Report(results, markdown(rate_hz, durations, idle_hz, measure_s))
