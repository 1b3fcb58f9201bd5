"""Truth simulator: presets, schedule, clocks, host times, answer key, files and errors."""

import math

import numpy as np
import pytest

from acq.errors import PolecalError
from calib import frames as F
from fusion.sim import SCENARIOS, SimParams, SimulationError, load_npz, resolve, simulate
from fusion.sim import quat as Q


@pytest.fixture(scope="module")
def deck():
    return simulate("deck", 300.0, seed=21)


@pytest.fixture(scope="module")
def dive():
    return simulate("dive", 900.0, seed=22)


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_every_preset_runs_and_fills_every_stream(scenario):
    res = simulate(scenario, 30.0, seed=1)
    p = res.params
    n_truth = len(res.truth["t_s"])
    assert n_truth == 30 * int(p.truth_rate_hz) + 1
    for key in ("q_b_to_w", "q_mu_to_w", "q_mu_to_b"):
        assert res.truth[key].shape == (n_truth, 4)
        np.testing.assert_allclose(np.linalg.norm(res.truth[key], axis=1), 1.0, atol=1e-12)
    assert res.gx3.ticks.dtype == np.uint32 and res.gx3.gyro_radps.shape == (len(res.gx3), 3)
    assert abs(len(res.gx3) - 30 * p.gx3_rate_hz) <= p.gx3_rate_hz  # offsets shift the first sample
    assert len(res.phins) == 30 * 20 + 1 and len(res.adv) == 30 * 16 + 1
    for stream, samples in (("gx3", res.gx3), ("phins", res.phins), ("adv", res.adv)):
        assert res.host_time_s[stream].shape == samples.t_s.shape
        assert np.all((samples.t_s >= 0.0) & (samples.t_s <= 30.0))
        assert np.all(np.isfinite(samples.t_s))
    assert res.gx3_clean.q_mu_to_w is not None and res.gx3.q_mu_to_w is None


def test_same_seed_same_world_other_seed_other_world():
    a, b, c = (simulate("flex", 20.0, seed=s) for s in (5, 5, 6))
    for key in a.truth:
        np.testing.assert_array_equal(a.truth[key], b.truth[key])
    np.testing.assert_array_equal(a.gx3.gyro_radps, b.gx3.gyro_radps)
    np.testing.assert_array_equal(a.host_time_s["phins"], b.host_time_s["phins"])
    assert a.params == b.params
    assert not np.allclose(a.truth["flex_tilt_rad"], c.truth["flex_tilt_rad"])
    assert a.params.gyro_bias_radps != c.params.gyro_bias_radps


def test_sensor_settings_do_not_change_the_world():
    a = simulate("dive", 20.0, seed=5)
    b = simulate("dive", 20.0, seed=5, gyro_white_radps_rthz=1e-2, phins_rate_hz=50.0)
    np.testing.assert_array_equal(a.truth["q_mu_to_w"], b.truth["q_mu_to_w"])
    np.testing.assert_array_equal(a.gx3_clean.gyro_radps, b.gx3_clean.gyro_radps)
    assert len(b.phins) == 20 * 50 + 1


def _integral(t, x, start, end):
    m = (t >= start) & (t <= end)
    return np.trapezoid(x[m], t[m], axis=0)


def test_deck_hand_rotations_turn_the_microstrain_about_its_own_axes(deck):
    t = deck.truth
    kind, axis, sign = t["segment_kind"], t["segment_axis"], t["segment_sign"]
    hand = np.flatnonzero(kind == "hand")
    # +X out, back, −X out, back, then Y, then Z.
    assert list(axis[hand]) == [0] * 4 + [1] * 4 + [2] * 4
    assert list(sign[hand]) == [1, -1, -1, 1] * 3
    assert np.all(t["segment_frame"][hand] == "mu")
    g = deck.gx3_clean
    for i in hand:
        start, end = t["segment_t_s"][i]
        turned = _integral(g.t_s, g.gyro_radps, start - 0.5, end + 0.5)
        assert turned[axis[i]] == pytest.approx(sign[i] * math.pi / 2, abs=2e-3)
        others = np.delete(turned, axis[i])
        assert np.all(np.abs(others) < 2e-3)  # flex only
        peak = np.abs(g.gyro_radps[(g.t_s >= start) & (g.t_s <= end), axis[i]]).max()
        assert peak == pytest.approx(1.0, rel=0.05)  # ~1 rad/s peak
        still = (t["t_s"] >= start) & (t["t_s"] <= end)
        assert np.all(t["omega_b_radps"][still] == 0.0)  # the vehicle does not move
    # Between hand rotations the Microstrain sits at its (true) mount.
    last_hand_end = t["segment_t_s"][hand[-1], 1]
    rest = (t["t_s"] > last_hand_end + 1.0) & (t["t_s"] < last_hand_end + 4.0)
    q_true_mu_b = F.conjugate(np.array(deck.derived["q_b_to_mu_true"]))
    tilt = np.linalg.norm(t["flex_tilt_rad"][rest], axis=1)
    assert np.all(F.angle_between(t["q_mu_to_b"][rest], q_true_mu_b) <= tilt + 1e-9)


def test_deck_swings_rotate_the_vehicle_about_single_body_axes_then_all(deck):
    t, nav = deck.truth, deck.phins_clean
    swing = np.flatnonzero(t["segment_kind"] == "swing")
    assert list(t["segment_axis"][swing]) == [0] * 4 + [1] * 4 + [2] * 4
    assert np.all(t["segment_frame"][swing] == "b")
    for i in swing:
        start, end = t["segment_t_s"][i]
        ax = t["segment_axis"][i]
        inside = (t["t_s"] >= start) & (t["t_s"] <= end)
        others = np.delete(t["omega_b_radps"][inside], ax, axis=1)
        assert np.abs(others).max() < 1e-12  # a pure body-axis rotation
        turned = _integral(nav.t_s, nav.rates_b_radps, start - 0.2, end + 0.2)
        assert turned[ax] == pytest.approx(t["segment_angle_rad"][i], abs=1e-3)
    mixed = np.flatnonzero(t["segment_kind"] == "mixed")
    assert len(mixed) == 1
    start, end = t["segment_t_s"][mixed[0]]
    inside = (t["t_s"] >= start) & (t["t_s"] <= end)
    assert np.all(np.std(t["omega_b_radps"][inside], axis=0) > 0.03)  # all three axes excited


def test_dive_descends_then_flies_lawnmower_legs_with_180_degree_turns(dive):
    t, p = dive.truth, dive.params
    kinds = list(t["segment_kind"])
    assert kinds[0] == "descent" and "leg" in kinds and "turn" in kinds
    descent_end = t["segment_t_s"][0, 1]
    depth = t["pos_ned_m"][:, 2]
    assert depth[np.searchsorted(t["t_s"], descent_end)] > 0.5 * p.descent_rate_mps * descent_end
    heading = t["euler_rad"][:, 2]
    turns = np.flatnonzero(t["segment_kind"] == "turn")
    assert len(turns) >= 3
    signs = t["segment_sign"][turns]
    assert np.all(signs[1:] == -signs[:-1])  # alternately starboard and port: a lawn-mower
    for i in turns:
        k0, k1 = np.searchsorted(t["t_s"], t["segment_t_s"][i])
        turned = heading[k1] - heading[k0]
        assert turned == pytest.approx(t["segment_sign"][i] * math.pi, abs=2 * p.yaw_amp_rad)
    legs = np.flatnonzero(t["segment_kind"] == "leg")
    k0, k1 = np.searchsorted(t["t_s"], t["segment_t_s"][legs[1]])
    speed = np.linalg.norm(t["vel_ned_mps"][k0:k1, :2], axis=1)
    assert np.median(speed) == pytest.approx(p.survey_speed_mps, abs=0.1)
    # Roll and pitch of a few degrees; every body axis sees rotation.
    assert 0.5 < np.degrees(np.std(t["euler_rad"][:, 0])) < 5.0
    assert np.all(np.std(t["omega_b_radps"], axis=0) > 1e-3)


@pytest.mark.parametrize("how", [dict(scenario="lawnmower"), dict(scenario="dive", yaw_only=True)])
def test_yaw_only_motion_has_no_roll_or_pitch(how):
    res = simulate(duration_s=400.0, seed=23, **how)
    t = res.truth
    assert np.all(t["euler_rad"][:, :2] == 0.0)
    assert np.all(t["omega_b_radps"][:, :2] == 0.0)
    assert np.std(t["omega_b_radps"][:, 2]) > 0.01
    assert res.params.yaw_only is True


def test_flex_preset_vibrates_strongly_and_dive_only_a_little(dive):
    flex = simulate("flex", 300.0, seed=24)
    rms = np.degrees(flex.derived["flex_tilt_rms_rad"])
    assert 0.1 <= rms <= 0.5
    assert np.degrees(dive.derived["flex_tilt_rms_rad"]) < 0.1
    p = flex.params
    pole = np.subtract(p.lever_arm_m, p.pivot_m)
    along = flex.truth["flex_tilt_rad"] @ (pole / np.linalg.norm(pole))
    assert np.abs(along).max() < 1e-12  # bending only, no torsion
    # The vibration is at the pole's natural frequency.
    tilt = flex.truth["flex_tilt_rad"][:, 1]
    spectrum = np.abs(np.fft.rfft(tilt - tilt.mean()))
    freqs = np.fft.rfftfreq(len(tilt), 1.0 / p.truth_rate_hz)
    assert freqs[np.argmax(spectrum)] == pytest.approx(p.flex_freq_hz, rel=0.1)


def test_gx3_ticks_wrap_and_follow_the_documented_clock():
    ticks0 = 2**32 - 62_500 * 5  # wraps 5 s into the run
    res = simulate("dive", 20.0, seed=25, gx3_initial_ticks=ticks0, gx3_drift_ppm=80.0,
                   gx3_clock_offset_s=0.3, gx3_time_offset_s=0.02)
    ticks = res.gx3.ticks
    assert ticks.dtype == np.uint32
    steps = np.diff(ticks.astype(np.int64))
    assert np.count_nonzero(steps < 0) == 1  # exactly one wrap
    assert np.all(steps % 2**32 == 625)  # 62 500 / 100 Hz
    unwrapped = ticks0 + np.concatenate([[0], np.cumsum(steps % 2**32)])
    # t_s = clock offset + elapsed ticks / 62 500 / (1 + ppm·1e-6) + time offset
    expected = 0.3 + (unwrapped - ticks0) / 62_500 / (1 + 80e-6) + 0.02
    np.testing.assert_allclose(res.gx3.t_s, expected, atol=1e-12, rtol=0)
    assert res.gx3.ticks[0] == ticks0
    assert res.derived["gx3_clock_zero_s"] == pytest.approx(0.3 - ticks0 / 62_500 / (1 + 80e-6))


def test_gx3_time_offset_sign_samples_are_valid_later_than_their_clock():
    # Clock offset 0, no drift, 40 ms offset: clock times k/100, validity k/100 + 0.04.
    res = simulate("flex", 20.0, seed=26, gx3_clock_offset_s=0.0, gx3_drift_ppm=0.0, gx3_time_offset_s=0.04)
    t, g = res.truth, res.gx3_clean
    np.testing.assert_allclose(g.t_s, np.arange(len(g)) / 100.0 + 0.04, atol=1e-12)
    k = np.rint(g.t_s * 100.0).astype(int)
    at_validity = F.angle_between(g.q_mu_to_w, t["q_mu_to_w"][k])
    at_clock = F.angle_between(g.q_mu_to_w, t["q_mu_to_w"][k - 4])
    assert at_validity.max() < 1e-12 and at_clock.mean() > 1e-4


def test_host_arrivals_are_late_never_early_and_monotonic():
    res = simulate("dive", 600.0, seed=27, host_stall_rate_hz=0.05, phins_latency_s=0.012)
    p = res.params
    for stream, samples, extra in (("gx3", res.gx3, 0.0), ("phins", res.phins, 0.012), ("adv", res.adv, 0.0)):
        host = res.host_time_s[stream]
        latency = host - samples.t_s - extra
        assert latency.min() >= p.host_base_latency_s - 1e-12
        assert np.all(np.diff(host) >= 0.0)
        assert np.median(latency) < p.host_base_latency_s + p.host_jitter_s
        assert latency.max() > 0.05  # stalls delayed some samples by up to 100 ms
        assert latency.max() <= p.host_base_latency_s + p.host_jitter_s + p.host_stall_s + 1e-9


def test_answer_key_true_mount_is_nominal_composed_with_the_error():
    res = simulate("dive", 10.0, seed=28)
    p = res.params
    expected = F.compose(np.array(p.q_b_to_mu_nominal), F.exp_map(np.array(p.mount_error_rad)))
    assert F.angle_between(np.array(res.derived["q_b_to_mu_true"]), expected) < 1e-12
    assert F.angle_between(np.array(p.q_b_to_mu_nominal), expected) == pytest.approx(
        np.linalg.norm(p.mount_error_rad), abs=1e-12)
    assert 0.0 < res.derived["mount_error_deg"] < 6.0
    assert 0.0 <= p.gx3_time_offset_s <= 0.05 and abs(p.gx3_drift_ppm) <= 100.0
    set_error = simulate("dive", 10.0, seed=28, mount_error_rad=(0.0, 0.0, 0.0))
    np.testing.assert_allclose(set_error.derived["q_b_to_mu_true"], p.q_b_to_mu_nominal, atol=1e-12)


def test_npz_round_trip(tmp_path):
    res = simulate("deck", 30.0, seed=29)
    path = res.save_npz(tmp_path / "run.npz")
    back = load_npz(path)
    assert back.params == res.params
    assert back.derived == res.derived
    assert set(back.truth) == set(res.truth)
    for key, value in res.truth.items():
        np.testing.assert_array_equal(back.truth[key], value)
        assert back.truth[key].dtype == value.dtype
    for part in ("gx3", "gx3_clean", "phins", "phins_clean", "adv", "adv_clean"):
        a, b = getattr(res, part), getattr(back, part)
        for name, value in vars(a).items():
            if value is None:
                assert getattr(b, name) is None
            else:
                np.testing.assert_array_equal(getattr(b, name), value)
    for stream, value in res.host_time_s.items():
        np.testing.assert_array_equal(back.host_time_s[stream], value)
    assert back.gx3.ticks.dtype == np.uint32


def test_quaternion_helpers_agree_with_calib_frames():
    rng = np.random.default_rng(0)
    r, pch, h = rng.uniform(-1, 1, (3, 50))
    assert F.angle_between(Q.from_euler(r, pch, h), F.quat_from_rph(r, pch, h)).max() < 1e-12
    v = rng.normal(size=(50, 3))
    qa, qb = F.exp_map(v), F.exp_map(v[::-1])
    assert F.angle_between(Q.mul(qa, qb), F.compose(qa, qb)).max() < 1e-12
    assert F.angle_between(Q.from_rotvec(v * 1e-9), F.exp_map(v * 1e-9)).max() < 1e-15
    np.testing.assert_allclose(Q.rotate(qa, v), F.rotate(qa, v), atol=1e-12)
    np.testing.assert_allclose(Q.rotate_inv(qa, v), F.rotate(F.conjugate(qa), v), atol=1e-12)


@pytest.mark.parametrize("change, words", [
    (dict(scenario="orbit"), "unknown scenario 'orbit'"),
    (dict(duration_s=-5.0), "duration_s = -5.0"),
    (dict(flex_damping=1.5), "flex_damping = 1.5"),
    (dict(gx3_rate_hz=0.0), "gx3_rate_hz = 0.0"),
    (dict(lever_arm_m=(1.0, 2.0)), "lever_arm_m must be 3 finite numbers"),
    (dict(gx3_initial_ticks=2**32), "gx3_initial_ticks"),
    (dict(flex_freq_hz=40.0), "internal_rate_hz"),
    (dict(seed=-1), "seed = -1"),
])
def test_bad_parameters_raise_one_line_errors(change, words):
    with pytest.raises(SimulationError) as info:
        resolve(SimParams().replace(**change))
    assert words in str(info.value) and "\n" not in str(info.value)
    assert isinstance(info.value, PolecalError)


def test_unknown_parameter_and_too_strong_flex_are_errors():
    with pytest.raises(SimulationError, match="unknown simulation parameter 'gyro_noise'"):
        simulate("dive", 10.0, gyro_noise=1.0)
    with pytest.raises(SimulationError, match="pole flex tilt reached"):
        simulate("flex", 10.0, flex_random_rms_rad=0.5)


def test_file_errors_are_simulation_errors(tmp_path):
    res = simulate("dive", 5.0, seed=1)
    with pytest.raises(SimulationError, match="cannot write"):
        res.save_npz(tmp_path / "missing" / "run.npz")
    with pytest.raises(SimulationError, match="not found"):
        load_npz(tmp_path / "nothing.npz")
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, x=np.zeros(3))
    with pytest.raises(SimulationError, match="not a polecal simulation file"):
        load_npz(foreign)
    garbage = tmp_path / "garbage.npz"
    garbage.write_bytes(b"not a zip")
    with pytest.raises(SimulationError, match="not a readable"):
        load_npz(garbage)
