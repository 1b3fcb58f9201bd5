"""Simulated fusion cases with known truth, shared by the fusion tests and bench/bench_fusion.py.

:func:`make_case` simulates a run (fusion.sim), aligns the GX3 and PHINS samples
(:func:`fusion.model.inputs.align_inputs`, the GX3 validity times being true times already),
builds the geometry an alignment would give (the true mount, the true constant gyro bias as
prior with a 1σ that covers its drift) and evaluates the truth *exactly at the GX3 times*
(fusion.sim.world.World — the stored truth grid is offset from the GX3 clock).

The tests here check the truth itself against independent constructions, so the other tests
can trust it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from calib import frames
from fusion.model.deltas import truth_delta_v
from fusion.model.inputs import FusionInputs, Geometry, align_inputs
from fusion.model.noise import ImuNoise
from fusion.sim import SimResult, simulate
from fusion.sim.world import World, chunked

DEG = math.pi / 180.0
BURN_IN_S = 60.0
"""Samples within this long of the start are left out of error statistics (filter start-up)."""


@dataclass
class Case:
    """One simulated run: ``sim``, ``inputs``, ``geometry``, ``noise``, the truth at the input
    times (``truth``), its motion delta ``dv_true`` (N, 3) and the statistics mask ``keep`` (N,)."""

    sim: SimResult
    inputs: FusionInputs
    geometry: Geometry
    noise: ImuNoise
    truth: dict[str, np.ndarray]
    dv_true: np.ndarray
    keep: np.ndarray

    def rms(self, dv: np.ndarray) -> float:
        """3-D RMS error (m/s) of a motion-delta estimate (N, 3) over the kept samples."""
        err = dv[self.keep] - self.dv_true[self.keep]
        return float(np.sqrt(np.mean(np.einsum("ij,ij->i", err, err))))


def make_case(scenario: str = "dive", duration_s: float = 600.0, seed: int = 1, *, flex_rms_deg: float | None = None,
              flex_hz: float | None = None, gyro_bias_sigma_radps: float = 2e-4, **overrides) -> Case:
    """Simulate and prepare a case (module docstring); ``overrides`` go to :func:`fusion.sim.simulate`."""
    if flex_rms_deg is not None:
        overrides["flex_random_rms_rad"] = flex_rms_deg * DEG
    if flex_hz is not None:
        overrides["flex_freq_hz"] = flex_hz
    sim = simulate(scenario, duration_s, seed, **overrides)
    p = sim.params
    inputs = align_inputs(sim.gx3, sim.phins)
    geometry = Geometry(lever_arm_m=p.lever_arm_m, pivot_m=p.pivot_m, adv_lever_arm_m=p.adv_lever_arm_m,
                        q_b_to_mu=p.q_b_to_mu_true, q_b_to_adv=p.q_b_to_adv, gyro_bias_radps=p.gyro_bias_radps,
                        gyro_bias_sigma_radps=gyro_bias_sigma_radps, accel_bias_sigma_mps2=0.05,
                        latitude_deg=p.latitude_deg)
    noise = ImuNoise.from_config(bias_instability_tau_s=p.bias_instability_tau_s)
    truth = chunked(World(p).truth, inputs.t_s)
    dv = truth_delta_v(truth["q_b_to_w"], truth["vel_ned_mps"], truth["v_mu_ned_mps"], truth["omega_b_radps"],
                       np.array(p.lever_arm_m))
    keep = inputs.t_s >= inputs.t_s[0] + BURN_IN_S
    return Case(sim, inputs, geometry, noise, truth, dv, keep)


@pytest.fixture(scope="module")
def flexing():
    return make_case("dive", 120.0, seed=4, flex_rms_deg=0.3, flex_hz=3.0, pivot_m=(0.2, 0.1, 0.1))


def test_truth_delta_v_is_the_tip_velocity_relative_to_the_rigid_point(flexing):
    """Δv_b from its definition (report eq. 2.4) against the pole kinematics rebuilt with scipy:
    tip at p + Exp(δθ)(l − p), Δv_b = ω_b × (tip − l) + d/dt tip (central differences)."""
    c = flexing
    p = np.array(c.sim.params.pivot_m)
    l = np.array(c.sim.params.lever_arm_m)
    t = c.inputs.t_s[100:400]
    h = 1e-4
    world = World(c.sim.params)

    def tip(tt):
        tilt = world.truth(tt)["flex_tilt_rad"]
        return p + frames.rotate(frames.exp_map(tilt), np.broadcast_to(l - p, tilt.shape))

    tip_rate = (tip(t + h) - tip(t - h)) / (2.0 * h)
    omega = world.truth(t)["omega_b_radps"]
    expected = np.cross(omega, tip(t) - l) + tip_rate
    np.testing.assert_allclose(c.dv_true[100:400], expected, atol=2e-6, rtol=0.0)


def test_aligned_inputs_match_the_phins_truth_within_its_noise(flexing):
    c = flexing
    ph = c.sim.params
    # Attitude within a few times the PHINS attitude noise (0.002°) plus quantisation.
    angle = frames.angle_between(c.inputs.q_b_to_w, c.truth["q_b_to_w"])
    assert np.sqrt(np.mean(angle**2)) < 3.0 * ph.phins_attitude_noise_rad
    # Rates: PHINS white rate noise; their spline derivative is α within 1e-3 rad/s².
    np.testing.assert_allclose(c.inputs.omega_b_radps, c.truth["omega_b_radps"], atol=2e-5)
    assert np.sqrt(np.mean((c.inputs.alpha_b_radps2 - c.truth["alpha_b_radps2"]) ** 2)) < 2e-4
    # Velocity: the PHINS velocity noise (3 mm/s RMS) — interpolation adds nothing visible.
    rms_v = np.sqrt(np.mean((c.inputs.vel_ned_mps - c.truth["vel_ned_mps"]) ** 2))
    assert rms_v == pytest.approx(ph.phins_velocity_noise_mps, rel=0.15)
