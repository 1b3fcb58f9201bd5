"""The pole's slow tilt in the fine alignment's 1σ (calib/fine_align_tilt.py, DESIGN.md §5.9).

* :func:`tilt_covariance` against a Monte Carlo of its model (white tilt through the estimate's
  influence, the cross product by numpy).
* The tilt's low-frequency power as the whitener reads it from the residual's rise, against the
  closed form of a known tilt process.
* The GX3 white-noise floor held in every direction of the μ axes, not only on the diagonal.
* On truth-simulator dives with a broadly damped pole and a GX3 told (and made) free of bias wander, the
  rotation's 1σ is honest — the spectral model alone was 1.35 × too confident about the roll mount.
"""

from __future__ import annotations

import math

import numpy as np

from calib import frames
from calib.config import load_config
from calib.fine_align import fine_align
from calib.fine_align_spectrum import ResidualWhitener, _at_least
from calib.fine_align_tilt import tilt_covariance
from fusion.sim import FLEX_WORLDS, simulate
from tests.parallel import map_in_processes

STEP = 0.05  # s, a 20 Hz PHINS
DEG = math.pi / 180.0


def test_tilt_covariance_matches_a_monte_carlo_of_white_tilt():
    rng = np.random.default_rng(1)
    k, p = 400, 5
    influence = rng.standard_normal((k, 3, p)) * 1e-3
    rates = rng.standard_normal((k, 3)) * 0.05
    L = rng.standard_normal((3, 3)) * 1e-3
    power = L @ L.T
    draws = rng.standard_normal((4000, k, 3)) @ L.T  # tilt, white with covariance ``power``
    # e = Σ_k V_kᵀ ν_k with ν_k = φ_k × w_k (the pole's tilt turning the rates), crossed by numpy
    errors = np.einsum("kap,nka->np", influence, np.cross(draws, rates[None]))
    np.testing.assert_allclose(tilt_covariance(influence, rates, power), np.cov(errors.T), rtol=0.08,
                               atol=0.08 * np.abs(np.cov(errors.T)).max())


def _tilt_ar1(rng, k: int, rho: float, sd: float) -> np.ndarray:
    """A stationary AR(1) tilt (k + 1, 3) rad per axis: long-run variance ``sd² (1 + ρ)/(1 − ρ)``."""
    e = rng.standard_normal((k + 1 + 500, 3)) * sd * math.sqrt(1.0 - rho**2)
    x = np.zeros_like(e)
    for i in range(1, e.shape[0]):
        x[i] = rho * x[i - 1] + e[i]
    return x[500:]


def test_the_whitener_reads_the_tilts_low_frequency_power_from_its_rise():
    """Residuals ``(φ_k+1 − φ_k)/T + white`` with a known AR(1) tilt: the whitener's ``tilt_power`` is its
    long-run variance ``S_φ(0) = σ²(1 + ρ)/(1 − ρ)`` per interval (closed form), on each axis."""
    rng = np.random.default_rng(5)
    k, rho, sd, white = 24_000, 0.6, 0.3 * DEG, 2.3e-3
    tilt = _tilt_ar1(rng, k, rho, sd)
    residuals = np.diff(tilt, axis=0) / STEP + rng.standard_normal((k, 3)) * white
    t = np.arange(k) * STEP
    w = ResidualWhitener.fit(t, t + STEP, residuals - residuals.mean(axis=0), hold_below_hz=0.2,
                             floor=np.full(3, white**2))
    expected = sd**2 * (1 + rho) / (1 - rho)
    np.testing.assert_allclose(np.diag(w.tilt_power), expected, rtol=0.25)
    assert np.all(np.abs(w.tilt_power - np.diag(np.diag(w.tilt_power))) < 0.25 * expected)


def test_the_white_floor_holds_in_every_direction():
    floor = np.array([1.0, 2.0, 0.5])
    u = np.array([1.0, -1.0, 0.0]) / math.sqrt(2.0)
    S = np.diag(floor * 1.5) - 1.4 * np.outer(u, u) * math.sqrt(floor[0] * floor[1])  # quiet off-axis combination
    assert np.linalg.eigvalsh(np.diag(floor**-0.5) @ S @ np.diag(floor**-0.5)).min() < 1.0
    held = _at_least(S[None].astype(complex), floor)[0]
    scaled = np.diag(floor**-0.5) @ held @ np.diag(floor**-0.5)
    assert np.linalg.eigvalsh(scaled).min() >= 1.0 - 1e-12
    loud = np.diag(floor * 3.0) + 0.2 * np.ones((3, 3))
    np.testing.assert_allclose(_at_least(loud[None].astype(complex), floor)[0].real, loud, atol=1e-12)


class _Quiet:
    """A GX3 configured with its white noise alone (no bias instability, no rate random walk)."""

    def __init__(self, noise):
        self.gyro_white_radps_rthz = noise.gyro_white_radps_rthz
        self.gyro_bias_instability_radps = 0.0
        self.gyro_bias_walk_radps2_rthz = 0.0


def broadband_rotation_z(seed: int) -> np.ndarray:
    """Normalised rotation errors (3,) of one 10-minute broadband dive, GX3 free of bias wander and told so."""
    sim = simulate("dive", 600.0, seed, **FLEX_WORLDS["broadband"], gyro_bias_instability_radps=0.0,
                   gyro_bias_walk_radps2_rthz=0.0)
    ms, nav = load_config().microstrain, sim.phins
    q_b_to_w = frames.quat_from_rph(nav.roll_rad, nav.pitch_rad, nav.heading_rad)
    result = fine_align(sim.gx3.t_s - sim.params.gx3_time_offset_s, sim.gx3.gyro_radps, nav.t_s, q_b_to_w,
                        pole_b=ms.lever_arm - ms.pivot, velocity_ned=nav.vel_ned_mps, noise=_Quiet(ms.noise))
    error = frames.log_map(frames.compose(frames.conjugate(result.q_b_to_mu), sim.params.q_b_to_mu_true))
    return error / (np.asarray(result.sigma["rotation_mrad"]) * 1e-3)


def test_a_broadly_damped_pole_leaves_the_rotation_sigma_honest():
    """20 seeded 10-minute dives, the pole damped to ζ = 0.5 at 2 Hz (0.3°): the RMS of each rotation's
    normalised error within 0.7–1.3 (issue 14). Without the tilt's share and the floor in every direction
    it was 1.35 about body X."""
    z = np.array(map_in_processes(broadband_rotation_z, range(1, 21)))
    rms = np.sqrt(np.mean(z**2, axis=0))
    assert np.all((rms > 0.7) & (rms < 1.3)), rms
