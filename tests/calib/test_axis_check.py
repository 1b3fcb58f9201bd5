"""Axis check (issue 5 §2, report 1.4.4) against the truth simulator's deck schedule.

The deck preset turns the GX3 by hand about its own axes (+X out and back, −X out and back,
then Y, then Z) with the vehicle still, then swings the whole vehicle about its body axes the
same way; its schedule is in ``truth["segment_*"]``. Faults are made by transforming the
simulated rates (negated column, swapped columns, dropped rotations) and must be named.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib import frames
from calib.axis_check import (
    AxisCheckOptions,
    axis_check,
    detect_rotations,
    parse_axis_label,
)
from calib.errors import CalibrationError
from calib.report_plots import plot_axis_check
from fusion.sim import simulate

PROTOCOL = ["+X", "-X", "+Y", "-Y", "+Z", "-Z"]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def sim():
    return simulate("deck", 240.0, 1)


def _schedule(sim, kind):
    tr = sim.truth
    sel = tr["segment_kind"] == kind
    return (tr["segment_t_s"][sel], tr["segment_axis"][sel], tr["segment_sign"][sel],
            tr["segment_angle_rad"][sel])


@pytest.fixture(scope="module")
def hand(sim):
    """GX3 rates (μ) over the hand rotations, and their schedule."""
    times, axes, signs, angles = _schedule(sim, "hand")
    keep = sim.gx3.t_s < times[-1, 1] + 3.0
    return sim.gx3.t_s[keep], sim.gx3.gyro_radps[keep], (times, axes, signs, angles)


@pytest.fixture(scope="module")
def swings(sim):
    """PHINS (b) and GX3 (μ) rates over the crane swings, and their schedule."""
    times, axes, signs, angles = _schedule(sim, "swing")
    t0, t1 = times[0, 0] - 3.0, times[-1, 1] + 2.0
    p = (sim.phins.t_s >= t0) & (sim.phins.t_s <= t1)
    g = (sim.gx3.t_s >= t0 - 1.0) & (sim.gx3.t_s <= t1 + 1.0)
    return (sim.phins.t_s[p], sim.phins.rates_b_radps[p], sim.gx3.t_s[g], sim.gx3.gyro_radps[g],
            (times, axes, signs, angles))


def _labels(result):
    return {a: result.axes[a].verdict for a in "XYZ"}


# --------------------------------------------------------------------------------------------
# Detection against the schedule and closed forms


def test_detects_every_hand_rotation_at_the_scheduled_time_axis_and_sign(hand):
    t, w, (times, axes, signs, angles) = hand
    segments = detect_rotations(t, w)
    assert len(segments) == len(times) == 12
    for seg, (t0, t1), axis, sign, angle in zip(segments, times, axes, signs, angles, strict=True):
        assert (seg.axis, seg.sign) == (axis, sign)
        assert abs(seg.start_s - t0) < 0.4 and abs(seg.end_s - t1) < 0.4
        assert np.degrees(seg.angle_rad) == pytest.approx(np.degrees(abs(angle)), abs=1.5)
        assert seg.purity > 0.99


def test_purity_of_a_steady_off_axis_rotation_is_the_cosine_of_its_tilt():
    """A rotation about an axis 25° off X: purity cos 25°, rotation vector angle · axis."""
    rate_hz, tilt = 100.0, np.radians(25.0)
    t = np.arange(0.0, 20.0, 1.0 / rate_hz)
    axis = np.array([np.cos(tilt), np.sin(tilt), 0.0])
    moving = (t > 5.0) & (t < 8.0)
    theta_dot = np.where(moving, 0.5 * np.pi / 3.0 * (1.0 - np.cos(2 * np.pi * (t - 5.0) / 3.0)), 0.0)
    omega = theta_dot[:, None] * axis + np.random.default_rng(4).normal(0.0, 1e-3, (t.size, 3))
    (seg,) = detect_rotations(t, omega)
    assert seg.purity == pytest.approx(np.cos(tilt), abs=0.01)
    np.testing.assert_allclose(seg.rotvec_rad, 0.5 * np.pi * axis, atol=0.01)  # 90° in all
    assert (seg.label, seg.peak_rate_radps) == ("+X", pytest.approx(np.pi / 3.0, rel=0.02))


def test_out_and_back_without_a_pause_gives_two_rotations():
    t = np.arange(0.0, 12.0, 0.01)
    rate = np.where((t > 4.0) & (t < 8.0), np.sin(2 * np.pi * (t - 4.0) / 4.0), 0.0)  # +Z then -Z, no stop
    omega = np.column_stack([np.zeros_like(t), np.zeros_like(t), rate])
    segments = detect_rotations(t, omega)
    assert [s.label for s in segments] == ["+Z", "-Z"]
    each = np.degrees(2.0 * 2.0 / np.pi)  # ∫ sin over half a 4 s period
    assert all(np.degrees(s.angle_rad) == pytest.approx(each, abs=2.0) for s in segments)


# --------------------------------------------------------------------------------------------
# Guided mode on the GX3 hand rotations


def test_correct_gx3_passes(hand):
    t, w, _ = hand
    result = axis_check(t, w, expected=PROTOCOL, sensor="GX3")
    assert result.passed and result.sign_checked and result.mode == "guided"
    assert _labels(result) == {"X": "ok", "Y": "ok", "Z": "ok"}
    assert [tr.status for tr in result.trials] == ["ok"] * 6
    assert result.extra_segments == []  # every rotation is a prompt's or its return
    assert all(tr.return_segment is not None for tr in result.trials)
    json.dumps(result.to_dict())
    assert "PASS" in result.summary_text()


def test_negated_y_is_named(hand):
    t, w, _ = hand
    w = w * np.array([1.0, -1.0, 1.0])
    result = axis_check(t, w, expected=PROTOCOL, sensor="GX3")
    assert not result.passed
    assert _labels(result) == {"X": "ok", "Y": "negated", "Z": "ok"}
    assert result.axes["Y"].reads_as == "-Y"
    assert "Y reads negated: a rotation about +Y was measured as -Y" in result.axes["Y"].message
    assert "FAIL" in result.summary_text()


def test_swapped_x_and_z_are_named(hand):
    t, w, _ = hand
    result = axis_check(t, w[:, [2, 1, 0]], expected=PROTOCOL, sensor="GX3")
    assert _labels(result) == {"X": "swapped-with-Z", "Y": "ok", "Z": "swapped-with-X"}
    assert (result.axes["X"].reads_as, result.axes["Z"].reads_as) == ("+Z", "+X")
    assert result.axes["X"].message.startswith("X and Z swapped")
    assert not result.passed


def test_swap_with_a_sign_flip_reports_the_signs(hand):
    t, w, _ = hand
    measured = np.column_stack([w[:, 2], w[:, 1], -w[:, 0]])  # x_meas = z, z_meas = −x
    result = axis_check(t, measured, expected=PROTOCOL, sensor="GX3")
    assert _labels(result) == {"X": "swapped-with-Z", "Y": "ok", "Z": "swapped-with-X"}
    assert (result.axes["X"].reads_as, result.axes["Z"].reads_as) == ("-Z", "+X")
    assert "+X was measured as -Z" in result.axes["X"].message


def test_cyclic_axis_permutation_is_named(hand):
    t, w, _ = hand
    result = axis_check(t, w[:, [1, 2, 0]], expected=PROTOCOL)  # X reads as Z, Y as X, Z as Y
    assert {a: result.axes[a].reads_as for a in "XYZ"} == {"X": "+Z", "Y": "+X", "Z": "+Y"}
    assert result.axes["X"].message.startswith("X reads as +Z")


def _drop(t, w, times, axes, axis):
    """The rotations about ``axis`` not done: the rates there replaced by a still stretch."""
    w = w.copy()
    still = w[t < 9.0]
    for (t0, t1), a in zip(times, axes, strict=True):
        if a == axis:
            m = (t >= t0 - 0.5) & (t <= t1 + 0.5)
            w[m] = still[: m.sum()]
    return w


def test_dropped_z_rotations_are_missing_in_guided_and_unguided_mode(hand):
    t, w, (times, axes, _, _) = hand
    w = _drop(t, w, times, axes, 2)
    guided = axis_check(t, w, expected=PROTOCOL)
    assert _labels(guided) == {"X": "ok", "Y": "ok", "Z": "missing"}
    assert guided.axes["Z"].message.startswith("no rotation about Z found")
    assert [tr.status for tr in guided.trials[4:]] == ["not-found", "not-found"]
    unguided = axis_check(t, w)
    assert _labels(unguided) == {"X": "ok", "Y": "ok", "Z": "missing"}
    assert "no rotation about Z found" in unguided.summary_text()


def test_only_one_sense_done_is_incomplete(hand):
    t, w, (times, axes, signs, _) = hand
    w = w.copy()
    still = w[t < 9.0]
    # only the first Z rotation (+Z out) done; a return alone would be a valid −Z rotation
    for (t0, t1) in times[axes == 2][1:]:
        m = (t >= t0 - 0.5) & (t <= t1 + 0.5)
        w[m] = still[: m.sum()]
    result = axis_check(t, w, expected=PROTOCOL)
    assert result.axes["Z"].verdict == "incomplete"
    assert "only the +Z rotation was found" in result.axes["Z"].message
    assert not result.passed


def _splice(t, w, times, order):
    """The log re-cut so the axes' gestures come in ``order`` (axis indices), times re-stamped."""
    dt = float(np.median(np.diff(t)))
    pieces = [w[t < times[0, 0] - 1.0]]
    for axis in order:
        start, end = times[4 * axis, 0] - 1.0, times[4 * axis + 3, 1] + 1.5
        pieces.append(w[(t >= start) & (t < end)])
    out = np.concatenate(pieces)
    return np.arange(out.shape[0]) * dt, out


def test_any_order_is_found(hand):
    t, w, (times, _, _, _) = hand
    t2, w2 = _splice(t, w, times, (2, 0, 1))
    assert axis_check(t2, w2).passed
    result = axis_check(t2, w2, expected=["+Z", "-Z", "+X", "-X", "+Y", "-Y"])
    assert result.passed
    negated = axis_check(t2, w2 * [1.0, 1.0, -1.0], expected=["+Z", "-Z", "+X", "-X", "+Y", "-Y"])
    assert _labels(negated) == {"X": "ok", "Y": "ok", "Z": "negated"}


def test_later_motion_in_the_log_is_reported_not_matched(sim, hand):
    """The whole deck log: prompts take the hand rotations; the crane swings after are extras."""
    _, _, (times, _, _, _) = hand
    result = axis_check(sim.gx3.t_s, sim.gx3.gyro_radps, expected=PROTOCOL, sensor="GX3")
    assert result.passed
    assert all(tr.end_s <= times[-1, 1] + 0.5 for tr in result.trials)
    assert len(result.extra_segments) == len(result.segments) - 12
    assert "matched no intended rotation" in result.notes[-1]


def test_windowed_prompts(hand):
    t, w, (times, _, _, _) = hand
    windows = [(label, times[2 * k, 0] - 1.0, times[2 * k + 1, 1] + 1.0) for k, label in enumerate(PROTOCOL)]
    assert axis_check(t, w, expected=windows).passed
    result = axis_check(t, w * [-1.0, 1.0, 1.0], expected=windows)
    assert _labels(result) == {"X": "negated", "Y": "ok", "Z": "ok"}
    # a prompt window in which nothing happened
    late = windows[:4] + [("+Z", 200.0, 210.0), ("-Z", 210.0, 220.0)]
    assert axis_check(t, w, expected=late).axes["Z"].verdict == "missing"


def test_impure_rotations_are_flagged(hand):
    t, w, _ = hand
    askew = Rotation.from_rotvec([0.0, 0.0, np.radians(40.0)]).apply(w)  # X, Y rotations 40° off axis
    guided = axis_check(t, askew, expected=PROTOCOL)
    assert _labels(guided) == {"X": "impure", "Y": "impure", "Z": "ok"}
    assert guided.axes["X"].purity == pytest.approx(np.cos(np.radians(40.0)), abs=0.02)
    assert "not clean" in guided.axes["X"].message
    assert _labels(axis_check(t, askew)) == {"X": "impure", "Y": "impure", "Z": "ok"}


def test_noise_only_finds_no_rotation_cleanly():
    rng = np.random.default_rng(7)
    t = np.arange(0.0, 60.0, 0.01)
    w = rng.normal(0.0, 5e-3, (t.size, 3)) + [3e-3, -1e-3, 2e-3]
    for result in (axis_check(t, w), axis_check(t, w, expected=PROTOCOL)):
        assert result.segments == [] and not result.passed
        assert _labels(result) == {"X": "missing", "Y": "missing", "Z": "missing"}
        assert result.notes[0].startswith("no rotation found")
        np.testing.assert_allclose(result.bias_radps, [3e-3, -1e-3, 2e-3], atol=5e-4)
    still = axis_check(t, np.zeros((t.size, 3)))  # a flat-lined sensor: floor 0, no crash
    assert still.noise_floor_radps == 0.0 and still.segments == []


# --------------------------------------------------------------------------------------------
# PHINS (crane swings) and GX3 against the PHINS


def test_phins_swings_pass_and_a_negated_pitch_rate_is_named(swings):
    t, w, _, _, (times, axes, signs, _) = swings
    segments = detect_rotations(t, w)
    assert [(s.axis, s.sign) for s in segments] == list(zip(axes, signs, strict=True))
    assert axis_check(t, w, expected=PROTOCOL, sensor="PHINS").passed
    result = axis_check(t, w * [1.0, -1.0, 1.0], expected=PROTOCOL, sensor="PHINS")
    assert _labels(result) == {"X": "ok", "Y": "negated", "Z": "ok"}
    assert "PHINS driver" in result.axes["Y"].message


def test_gx3_against_phins_through_the_coarse_mount(sim, swings):
    t_p, w_p, t_g, w_g, (_, axes, signs, _) = swings
    reference = (t_p, frames.rotate(np.array(sim.params.q_b_to_mu_nominal), w_p))
    ok = axis_check(t_g, w_g, reference=reference, sensor="GX3")
    assert ok.passed and ok.mode == "reference" and len(ok.trials) == 12
    # eq. 1.1 maps μx = −bz, μy = −by, μz = −bx: a swing about body ±X is a rotation about μ ∓Z, …
    body_to_mu = {0: (2, -1), 1: (1, -1), 2: (0, -1)}
    expected = ["+-"[int(sign * body_to_mu[axis][1] < 0)] + "XYZ"[body_to_mu[axis][0]]
                for axis, sign in zip(axes, signs, strict=True)]
    assert [tr.intended for tr in ok.trials] == expected
    swapped = axis_check(t_g, w_g[:, [2, 1, 0]], reference=reference, sensor="GX3")
    assert _labels(swapped) == {"X": "swapped-with-Z", "Y": "ok", "Z": "swapped-with-X"}
    dead = w_g.copy()
    dead[:, 2] = np.random.default_rng(2).normal(0.0, 5e-3, t_g.size)
    result = axis_check(t_g, dead, reference=reference, sensor="GX3")
    assert result.axes["Z"].verdict == "no-response"
    assert "Z gyro shows no response" in result.axes["Z"].message
    assert {result.axes["X"].verdict, result.axes["Y"].verdict} == {"ok"}


# --------------------------------------------------------------------------------------------
# Input errors, options, labels


def test_bad_input_is_refused_with_a_clear_message(hand):
    t, w, _ = hand
    with pytest.raises(CalibrationError, match=r"shape \(\d+, 3\)"):
        axis_check(t, w[:-1])
    with pytest.raises(CalibrationError, match="increase strictly"):
        axis_check(t[::-1], w)
    bad = w.copy()
    bad[5, 1] = np.nan
    with pytest.raises(CalibrationError, match=r"rates\[5\] is not finite"):
        axis_check(t, bad)
    with pytest.raises(CalibrationError, match="'\\+W' is not one of"):
        axis_check(t, w, expected=["+X", "+W"])
    with pytest.raises(CalibrationError, match="not both"):
        axis_check(t, w, expected=PROTOCOL, reference=(t, w))
    with pytest.raises(CalibrationError, match="list of labels"):
        axis_check(t, w, expected="+X")
    with pytest.raises(CalibrationError, match="one form for all items"):
        axis_check(t, w, expected=["+X", ("-X", 10.0, 20.0)])
    with pytest.raises(CalibrationError, match="t_end > t_start"):
        axis_check(t, w, expected=[("-X", 20.0, 10.0)])
    with pytest.raises(CalibrationError, match="purity_min"):
        AxisCheckOptions(purity_min=1.5)


def test_labels_parse():
    assert parse_axis_label("+X") == (0, 1)
    assert parse_axis_label("-y") == (1, -1)
    assert parse_axis_label("\u2212Z") == (2, -1)
    assert parse_axis_label("Z") == (2, 1)


# --------------------------------------------------------------------------------------------
# Figure


@pytest.mark.parametrize("mode", ["guided", "unguided", "reference"])
def test_plot_writes_a_png(tmp_path, sim, hand, swings, mode):
    if mode == "reference":
        t_p, w_p, t, w, _ = swings
        result = axis_check(t, w, reference=(t_p, frames.rotate(np.array(sim.params.q_b_to_mu_nominal), w_p)))
    else:
        t, w, _ = hand
        w = w * [1.0, -1.0, 1.0]
        result = axis_check(t, w, expected=PROTOCOL if mode == "guided" else None, sensor="GX3")
    path = plot_axis_check(result, t, w, tmp_path / f"axis_{mode}.png")
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC and len(data) > 10_000


def test_plot_to_an_unwritable_path_raises(tmp_path, hand):
    t, w, _ = hand
    result = axis_check(t, w)
    with pytest.raises(CalibrationError, match="cannot write"):
        plot_axis_check(result, t, w, tmp_path / "missing-dir" / "fig.png")


# --------------------------------------------------------------------------------------------
# The deck wizard's steps (polecal.deck.axis_steps), fed as its screen feeds it


def _run_wizard(t, w, open_s: float, tick_s: float = 0.25):
    """Drive an AxisWizard as AxisCheckScreen.tick does: opened at ``open_s``, every ``tick_s`` the
    GX3 rates since its ``since_s``; returns the wizard."""
    from polecal.deck.axis_steps import AxisWizard

    wizard = AxisWizard("GX3")
    wizard.begin(open_s)
    now = open_s
    while wizard.result is None and now < t[-1]:
        now += tick_s
        keep = (t >= wizard.since_s) & (t <= now)
        wizard.update(t[keep], w[keep])
    return wizard


@pytest.mark.parametrize("when", ["mid-turn", "held turned"])
def test_wizard_opened_late_judges_only_the_prompted_rotations(sim, when):
    """Opened while the technician is half-way through an earlier +X turn, or holds the sensor
    turned after it: that turn and its way back are not a step; the six prompted rotations that
    follow pass."""
    times, _, _, _ = _schedule(sim, "hand")
    t, w = sim.gx3.t_s, sim.gx3.gyro_radps
    before = t < times[1, 1] + 2.0  # an earlier +X turn and its return, then rest
    again = t >= times[0, 0] - 3.0  # then the prompted protocol, from rest
    shift = t[before][-1] + (t[1] - t[0]) - t[again][0]
    t_all = np.concatenate([t[before], t[again] + shift])
    w_all = np.concatenate([w[before], w[again]])
    opened = 0.5 * (times[0, 0] + times[0, 1]) if when == "mid-turn" else 0.5 * (times[0, 1] + times[1, 0])
    wizard = _run_wizard(t_all, w_all, open_s=opened)
    assert wizard.result is not None, [s.done for s in wizard.steps]
    assert wizard.result.passed, wizard.result.summary_text()
    assert all(s.rotation_s >= times[0, 0] - 3.0 + shift for s in wizard.steps)  # none from before the prompts


@pytest.mark.parametrize("open_s", [30.0, 54.0, 60.0])
def test_wizard_opened_late_on_the_deck_mock_blames_no_axis(sim, open_s):
    """``polecal deck --mock`` opened 30, 54 or 60 s in: the simulated hand turns do not follow the prompts
    (the later hand turns, then the vehicle's swings), so the check cannot pass, but a healthy GX3 is not
    called faulty: the verdict says the rotations were not as prompted (at 30 s two axes' prompts both
    read as Z: the readings together are no wiring fault, so none of them proves one)."""
    t, w = sim.gx3.t_s, sim.gx3.gyro_radps
    wizard = _run_wizard(t, w, open_s=open_s)
    result = wizard.result
    assert result is not None
    assert not result.fault_found, result.summary_text()
    assert result.verdict_word == "INCOMPLETE" and "FAIL" not in result.summary_text()
    assert any("did not follow the prompts" in v.message or "repeat" in v.message for v in result.axes.values())


def test_wizard_passes_over_the_vehicles_own_rotations(sim):
    """Opened during the crane swings (80 s in): the GX3 turns with the vehicle in its mount, which reads
    as a consistent axis permutation through the mount. With the PHINS rates the wizard passes over
    those rotations: no step is done by them and no axis is blamed; opened before the hand turns, the
    same wizard passes."""
    from calib import frames
    from calib.rates import rates_from_attitude

    t, w = sim.gx3.t_s, sim.gx3.gyro_radps
    nav = sim.phins
    t_v, omega_b = rates_from_attitude(nav.t_s, frames.quat_from_rph(nav.roll_rad, nav.pitch_rad, nav.heading_rad))
    vehicle_rate = np.linalg.norm(omega_b, axis=1)
    assert _run_wizard(t, w, open_s=80.0).result.fault_found  # without the PHINS: a false FAIL

    def run(open_s):
        from polecal.deck.axis_steps import AxisWizard

        wizard = AxisWizard("GX3")
        wizard.begin(open_s)
        now = open_s
        while wizard.result is None and now < t[-1]:
            now += 0.5
            keep, kv = (t >= wizard.since_s) & (t <= now), (t_v >= wizard.since_s) & (t_v <= now)
            wizard.update(t[keep], w[keep], (t_v[kv], vehicle_rate[kv]))
        return wizard

    swings = run(80.0)
    assert swings.result is None and not any(s.done for s in swings.steps)
    early = run(4.0)
    assert early.result is not None and early.result.passed, early.result.summary_text()
