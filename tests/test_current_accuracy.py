"""Issue 8 "Must show": 1-minute mean current within 5 mm/s of the simulator's known field with the
full model, on a short run of one seed (bench/bench_current.py runs more seeds and scenarios)."""

import numpy as np
import pytest

from bench.bench_current import TARGET_MPS, evaluate


@pytest.fixture(scope="module")
def errors():
    return evaluate("flex", 300.0, 2, methods=("raw", "dolfyn", "full"))


def test_full_model_one_minute_means_within_5_mm_per_s(errors):
    full = errors["full"].minute
    assert len(full) == 3  # complete minutes starting after the 60 s start-up: 120, 180 and 240 s
    assert np.max(full) <= TARGET_MPS


def test_full_model_beats_no_correction_and_dolfyn_in_the_same_run(errors):
    # The raw ADV velocity still holds the vehicle's ~1 m/s; dolfyn's high-passed accelerometer
    # integral leaves several mm/s in each minute.
    assert np.min(errors["raw"].minute) > 0.1
    assert np.sqrt(np.mean(errors["full"].minute ** 2)) < np.sqrt(np.mean(errors["dolfyn"].minute ** 2))
