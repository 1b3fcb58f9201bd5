"""Issue 8 "Must show": 1-minute mean current within 5 mm/s of the simulator's known field with the
full model, on a short run of one seed (bench/bench_current.py runs more seeds and scenarios); and
issue 15: the fused head motion (``full``, and ``polecal`` = ``full`` with the strapdown blend,
what ``polecal fuse`` gives) at least as good as the rigid-body formula for the 1-minute means,
on a flexing pole and on a near-rigid one (0.02°, where the configured flex prior used to
lose: 0.68 against 0.56 mm/s)."""

import numpy as np
import pytest

from bench.bench_current import TARGET_MPS, evaluate

METHODS = ("raw", "rigid", "dolfyn", "full", "polecal")


def _rms(e) -> float:
    return float(np.sqrt(np.mean(e.minute**2)))


@pytest.fixture(scope="module")
def errors():
    return evaluate("flex", 300.0, 2, methods=METHODS)


@pytest.fixture(scope="module")
def stiff():
    return evaluate("dive", 300.0, 2, methods=("rigid", "full", "polecal"))


def test_full_model_one_minute_means_within_5_mm_per_s(errors):
    full = errors["full"].minute
    assert len(full) == 3  # complete minutes starting after the 60 s start-up: 120, 180 and 240 s
    assert np.max(full) <= TARGET_MPS
    assert np.max(errors["polecal"].minute) <= TARGET_MPS


def test_full_model_beats_no_correction_and_dolfyn_in_the_same_run(errors):
    # The raw ADV velocity still holds the vehicle's ~1 m/s; dolfyn's high-passed accelerometer
    # integral leaves several mm/s in each minute.
    assert np.min(errors["raw"].minute) > 0.1
    assert _rms(errors["full"]) < _rms(errors["dolfyn"])


@pytest.mark.parametrize("method", ["full", "polecal"])
def test_fused_head_motion_beats_the_rigid_body_formula_on_a_flexing_pole(errors, method):
    # 0.3° of flex at 2 Hz: the rigid formula misses the head's flex (0.67 mm/s against 0.50).
    assert _rms(errors[method]) < 0.9 * _rms(errors["rigid"])


@pytest.mark.parametrize("method", ["full", "polecal"])
def test_fused_head_motion_matches_the_rigid_body_formula_on_a_stiff_pole(stiff, method):
    # 0.02° of flex: nothing for the fusion to add; it must not lose (the ADV noise, ~0.45 mm/s
    # per minute here, is common to both).
    assert _rms(stiff[method]) <= 1.05 * _rms(stiff["rigid"]) + 0.02e-3
