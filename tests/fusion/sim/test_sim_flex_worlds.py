"""Flexing-pole worlds of the truth simulator: spectra, second mode, torsion (fusion.sim.flex).

Checked against what each world promises, computed independently from the stored truth:
the RMS tilt asked for, where the tilt's power sits in frequency (Welch spectrum of the truth
tilt), torsion only about the pole axis and at its ratio, the first mode's draws untouched by
the extra modes, and the GX3 rates equal to the differentiated Microstrain attitude.
"""

import math

import numpy as np
import pytest
from scipy.signal import welch

from calib import frames as F
from fusion.sim import FLEX_WORLDS, SimulationError, load_npz, simulate
from polecal.cli import main

DEG = math.pi / 180.0


def _random_only(world: str, duration: float = 600.0, seed: int = 4, **extra):
    """A dive of ``world`` whose flex is the random vibration alone (no vehicle forcing)."""
    return simulate("dive", duration, seed, **{**FLEX_WORLDS[world], "flex_vehicle_gain": 0.0, **extra})


def _pole(sim) -> np.ndarray:
    d = np.subtract(sim.params.lever_arm_m, sim.params.pivot_m)
    return d / np.linalg.norm(d)


def _spectrum(sim) -> tuple[np.ndarray, np.ndarray]:
    """Welch spectrum (summed over axes) of the truth tilt: f (Hz), power."""
    tilt = sim.truth["flex_tilt_rad"]
    f, p = welch(tilt, fs=sim.params.truth_rate_hz, nperseg=4096, axis=0)
    return f, p.sum(axis=1)


def _share(f, p, low, high) -> float:
    band = (f >= low) & (f <= high)
    return float(p[band].sum() / p.sum())


@pytest.mark.parametrize("world", sorted(FLEX_WORLDS))
def test_each_world_gives_the_rms_tilt_asked_for(world):
    sim = _random_only(world)
    p = sim.params
    tilt = sim.truth["flex_tilt_rad"]
    along = tilt @ _pole(sim)
    bending = tilt - along[:, None] * _pole(sim)
    asked = math.hypot(p.flex_random_rms_rad, p.flex_mode2_rms_rad)
    rms = float(np.sqrt(np.mean(np.sum(bending**2, axis=1))))
    # 600 s of a mode with correlation time ≲ 5 s: the realised RMS is within ~15 % of the stationary one.
    assert rms == pytest.approx(asked, rel=0.2), f"{world}: bending RMS {rms / DEG:.3f}° against {asked / DEG:.3f}°"
    torsion = float(np.sqrt(np.mean(along**2)))
    if p.flex_torsion_ratio:
        assert torsion == pytest.approx(p.flex_torsion_ratio * p.flex_random_rms_rad, rel=0.2)
    else:
        assert torsion < 1e-12  # bending acts across the pole only


def test_spectra_put_the_power_where_they_say():
    f0 = 2.0
    shares = {}
    for spectrum in ("resonant", "broadband", "narrowband"):
        sim = _random_only("resonant", flex_spectrum=spectrum, flex_freq_hz=f0)
        f, p = _spectrum(sim)
        shares[spectrum] = _share(f, p, 0.8 * f0, 1.2 * f0)
    assert shares["resonant"] > 0.6, shares
    assert shares["narrowband"] > 0.9, shares
    assert shares["broadband"] < 0.35, shares  # spread from DC to about f_n


def test_second_mode_and_torsion_show_at_their_frequencies():
    sim = _random_only("two-mode")
    f, p = _spectrum(sim)
    assert _share(f, p, 4.5, 5.5) > 0.1 and _share(f, p, 1.2, 1.8) > 0.4
    sim = _random_only("torsion")
    t, d = sim.truth["flex_tilt_rad"], _pole(sim)
    f, p = welch(t @ d, fs=sim.params.truth_rate_hz, nperseg=4096)
    peak = f[np.argmax(p)]
    assert peak == pytest.approx(1.5 * sim.params.flex_freq_hz, rel=0.05)  # default torsion frequency


def test_extra_modes_leave_the_first_modes_draws():
    base = simulate("dive", 60.0, 8, **FLEX_WORLDS["resonant"])
    more = simulate("dive", 60.0, 8, **FLEX_WORLDS["resonant"], flex_torsion_ratio=0.1)
    diff = more.truth["flex_tilt_rad"] - base.truth["flex_tilt_rad"]
    d = _pole(base)
    across = diff - (diff @ d)[:, None] * d
    assert np.abs(across).max() < 1e-15 and np.abs(diff @ d).max() > 1e-4
    np.testing.assert_array_equal(base.phins.t_s, more.phins.t_s)


@pytest.mark.parametrize("world", ["two-mode", "torsion"])
def test_gx3_rates_match_the_differentiated_attitude(world):
    # GX3 samples on the truth grid (4 kHz, 2.5 ms off the forcing's 5 ms kinks), central differences.
    sim = simulate("dive", 20.0, 3, truth_rate_hz=4000.0, gx3_clock_offset_s=0.0, gx3_time_offset_s=0.0025,
                   gx3_drift_ppm=0.0, latitude_deg=None, **FLEX_WORLDS[world])
    t, g = sim.truth, sim.gx3_clean
    k = np.rint(g.t_s * 4000.0).astype(np.int64)
    ok = (k > 0) & (k < len(t["t_s"]) - 1)
    k = k[ok]
    q = t["q_mu_to_w"]
    omega = F.log_map(F.compose(F.conjugate(q[k - 1]), q[k + 1])) * 2000.0
    # h²/6·|ω̈| at h = 0.25 ms: the 5 Hz mode's forcing reaches 15 Hz, |ω̈| ≲ 1.75e-3·(30π)³ ≈ 150 rad/s³ → 1.6e-6.
    np.testing.assert_allclose(g.gyro_radps[ok], omega, atol=3e-6, rtol=0)


def test_bad_flex_world_parameters_are_one_line_errors():
    with pytest.raises(SimulationError, match="flex_spectrum"):
        simulate("dive", 5.0, flex_spectrum="pink")
    with pytest.raises(SimulationError, match="flex_mode2_freq_hz"):
        simulate("dive", 5.0, flex_mode2_rms_rad=0.001)
    with pytest.raises(SimulationError, match="internal_rate_hz"):
        simulate("dive", 5.0, flex_mode2_freq_hz=30.0, flex_mode2_rms_rad=0.001)


def test_simulate_command_takes_the_flex_options(tmp_path, capsys):
    from polecal.commands.simulate import FLEX_WORLD_NAMES

    assert set(FLEX_WORLD_NAMES) == set(FLEX_WORLDS)  # the --flex-world choices are the simulator's worlds
    out = tmp_path / "sim.npz"
    argv = ["simulate", "--duration", "10", "--out", str(out), "--flex-world", "two-mode", "--flex-rms", "0.4",
            "--flex-torsion", "0.1", "--flex-spectrum", "narrowband"]
    assert main(argv) == 0
    p = load_npz(out).params
    assert p.flex_random_rms_rad == pytest.approx(0.4 * DEG) and p.flex_mode2_freq_hz == 5.0
    assert p.flex_torsion_ratio == 0.1 and p.flex_spectrum == "narrowband"
    assert main(["simulate", "--duration", "5", "--out", str(out), "--flex-rms", "-1"]) == 2
    assert "--flex-rms" in capsys.readouterr().err
