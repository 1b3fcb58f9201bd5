"""The fine-alignment screen, driven with Pilot on emulated devices (PHINS Std Bin), against the CLI.

The vehicle swings about all three axes (the ``deck`` scenario's mixed swings, its earlier
phases cut off); the screen collects, shows its coverage, solves from its log and accepts the
result. ``polecal align fine`` run on the same log and window must give the same mount,
bias, time offset and skew, and both must be near the simulated truth.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
from pathlib import Path

import numpy as np

from acq.record.device_setup import device_specs
from calib import frames
from calib.config import load_config, to_dict
from fusion.sim import simulate
from polecal.cli import main as polecal_main
from polecal.deck.app import DeckApp
from polecal.deck.session import DeckSession
from polecal.mock_devices import MockDevices
from tests.polecal.deck.test_deck_app import FAST_HAND, _trimmed, wait_for
from tests.screens import screens_dir

MIXED_FROM_S = 143.0  # the mixed roll/pitch/heading swings run from ~141 s to ~187 s of a 200 s deck scenario


def swinging_sim(seconds: float):
    sim = simulate("deck", 200.0, 3, **FAST_HAND)
    t0 = float(sim.gx3.t_s[0]) + MIXED_FROM_S
    keep = {name: _trimmed(getattr(sim, name), t0) for name in ("gx3", "gx3_clean", "phins", "adv", "adv_clean")}
    end = t0 + seconds
    keep = {k: _trimmed_until(v, end) for k, v in keep.items()}
    return dataclasses.replace(sim, **keep)


def _trimmed_until(samples, t_end: float):
    keep = samples.t_s <= t_end
    n = len(samples.t_s)
    return dataclasses.replace(samples, **{f.name: getattr(samples, f.name)[keep] for f in dataclasses.fields(samples)
                                           if isinstance(getattr(samples, f.name), np.ndarray)
                                           and len(getattr(samples, f.name)) == n})


def stdbin_app(mock: MockDevices, tmp_path: Path) -> DeckApp:
    """The deck on the mock's GX3, Std Bin PHINS and, when it serves one, ADV."""
    config = load_config()
    specs = device_specs(gx3=mock.paths["gx3"], phins=[mock.paths["phins"]], gx3_baud=115200, phins_baud=460800,
                         gx3_protocol="gx3", phins_protocol="stdbin", configure=True, gx3_rate_hz=100.0,
                         adv=mock.paths.get("adv"), adv_coord="xyz")
    session = DeckSession(specs, tmp_path / "deck.mcap", config=to_dict(config))
    return DeckApp(session, config, tmp_path / "deck.toml")


def test_fine_alignment_from_the_ui_equals_the_cli(tmp_path):
    screens = str(screens_dir(tmp_path))
    sim = swinging_sim(24.0)

    async def main():
        with MockDevices(sim, phins_protocol="stdbin") as mock:
            app = stdbin_app(mock, tmp_path)
            async with app.run_test(size=(80, 24)) as pilot:
                await pilot.press("f")
                screen = app.screen
                await wait_for(pilot, lambda: screen.excitation is not None, 15.0, "coverage")
                cover_early = str(screen.query_one("#fine-cover").render())
                await wait_for(pilot, lambda: "observable" in str(screen.query_one("#fine-cover").render())
                               and app.session.now_s() - screen.begin_s > 16.0, 22.0, "observable motion")
                app.save_screenshot("fine_collect.svg", screens)
                await pilot.press("s")
                await wait_for(pilot, lambda: not screen.solving, 20.0, "the solver")
                assert screen.result is not None, screen.status
                await pilot.pause(0.3)
                app.save_screenshot("fine.svg", screens)
                await pilot.press("enter")
                await pilot.pause(0.2)
                await pilot.press("q")
            return screen, cover_early

    screen, cover_early = asyncio.run(main())
    assert "progress" in cover_early and "motion" in cover_early
    assert "1σ about motion axes" in cover_early  # per principal motion axis, named as such
    result, span, log = screen.result, screen.span, screen.log_used
    from polecal.deck.fine import result_text

    assert "rot 1σ body x/y/z" in result_text(result) and "ftol" not in result.message
    # the residual spectrum beside the fitted model, titled by the flex band (or its absence)
    assert screen.spectrum_title.startswith(("pole flex", "residual spectrum"))
    out = tmp_path / "cli.json"
    assert polecal_main(["align", "fine", str(log), "--json", str(out), "--window", f"{span[0]!r}:{span[1]!r}"]) == 0
    cli = json.loads(out.read_text())
    assert abs(abs(np.dot(cli["q_b_to_mu"], result.q_b_to_mu)) - 1.0) < 1e-12
    assert np.allclose(cli["gyro_bias_radps"], result.gyro_bias_radps, rtol=0, atol=1e-12)
    assert abs(cli["time_offset_s"] - result.time_offset_s) < 1e-9
    assert abs(cli["clock_skew_ppm"] - result.clock_skew_ppm) < 1e-6
    # the independent truth: the simulated mount, to a few 1σ
    assert np.degrees(frames.angle_between(result.q_b_to_mu, sim.params.q_b_to_mu_true)) < 0.2
    accepted = load_config(tmp_path / "deck.toml")
    assert abs(abs(np.dot(accepted.microstrain.mount_q_b_to_mu, result.q_b_to_mu)) - 1.0) < 1e-9
    assert np.allclose(accepted.calibration.gyro_bias_radps, result.gyro_bias_radps)
    assert accepted.calibration.time_offset_s == result.time_offset_s
    assert "polecal deck fine alignment" in accepted.calibration.produced_by


def test_coverage_names_the_unexcited_axis_of_yaw_only_motion():
    from calib.fine_align import FineAlignOptions
    from polecal.deck.fine import coverage, coverage_text

    sim = simulate("lawnmower", 140.0, 2)  # lawn-mower legs and turns: yaw only (DESIGN.md §5.2)
    g, p = sim.gx3, sim.phins
    rph = np.column_stack([p.roll_rad, p.pitch_rad, p.heading_rad])
    late = g.t_s > 60.0  # after the descent: legs and a turn
    text = coverage_text(coverage(g.t_s[late], g.gyro_radps[late], p.t_s[p.t_s > 60.0], rph[p.t_s > 60.0]),
                         FineAlignOptions())
    assert "rotation about body Z (yaw) unobservable: add roll or pitch motion" in text
    assert "progress" in text


def test_coverage_of_swings_about_all_axes_is_observable():
    from calib.fine_align import FineAlignOptions
    from polecal.deck.fine import coverage, coverage_text

    sim = swinging_sim(16.0)
    g, p = sim.gx3, sim.phins
    exc = coverage(g.t_s, g.gyro_radps, p.t_s, np.column_stack([p.roll_rad, p.pitch_rad, p.heading_rad]))
    assert np.all(np.degrees(exc.rate_rms_radps) > 2.0)  # °/s about every body axis
    assert "observable: press s to solve" in coverage_text(exc, FineAlignOptions())
