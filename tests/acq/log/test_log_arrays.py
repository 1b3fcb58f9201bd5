"""The whole-log reader (acq.log.arrays.load_log_arrays, acq.log.windows.read_channels): one pass over
the raw channels, the vectorised batch decoders, the whole record's clock discipline.

Truth: the live device streams fed read by read (``batch=False``, what the logger ran) and the
simulator's sample counts; the batch path must give every sample, value and stamp bit for bit.
"""

import numpy as np
import pytest

from acq.link.faults import FaultPlan
from acq.log.arrays import load_log_arrays
from acq.log.reader import open_log
from acq.log.windows import read_channels
from fusion.sim import simulate
from polecal.sim_log import write_sim_log
from tests.acq.log.test_log_windows import _rewrite


def assert_same_arrays(a, b):
    assert a.phins_has_rates == b.phins_has_rates
    for name in ("gx3", "phins", "adv"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is None:
            continue
        for key in x.__dataclass_fields__:
            u, v = getattr(x, key), getattr(y, key)
            assert (u is None) == (v is None), (name, key)
            if u is not None:
                np.testing.assert_array_equal(u, v, err_msg=f"{name}.{key}")


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("arrays")
    sim = simulate("dive", 60.0, 6)
    both = write_sim_log(sim, folder / "both.mcap", phins_protocol="both")
    stdbin = write_sim_log(sim, folder / "stdbin.mcap", phins_protocol="stdbin")
    damaged = _rewrite(both, folder / "damaged.mcap", damage=FaultPlan(drop=1e-3, flip=1e-3, garbage=5.0),
                       split=0.5, seed=4)
    return sim, both, stdbin, damaged


def test_batch_decoding_of_a_whole_log_equals_the_live_streams(logs):
    sim, both, stdbin, damaged = logs
    for path in (both, stdbin, damaged):
        batch = load_log_arrays(path)
        assert_same_arrays(batch, load_log_arrays(path, batch=False))
    assert len(batch.gx3) > 0.7 * len(sim.gx3) and len(batch.phins) > 0.7 * len(sim.phins)


def test_a_port_with_nmea_and_stdbin_gives_its_stdbin_epochs_alone(logs):
    sim, both, stdbin, _ = logs
    arrays = load_log_arrays(both)
    assert arrays.phins_has_rates  # not one NMEA epoch (no body rates) among them
    assert len(arrays.phins) == len(load_log_arrays(stdbin).phins) == len(sim.phins)


def test_how_often_the_reads_are_decoded_changes_nothing(logs):
    _, both, _, damaged = logs
    for path in (both, damaged):
        names = {"gx3": "gx3", "phins": "phins", "adv": "adv"}
        whole = read_channels(path, open_log(path), names)
        often = read_channels(path, open_log(path), names, decode_every=97)
        assert whole.keys() == often.keys() == {"gx3", "phins", "adv"}
        for kind, (host, dev, table) in whole.items():
            np.testing.assert_array_equal(host, often[kind][0])
            np.testing.assert_array_equal(dev, often[kind][1])
            assert table.keys() == often[kind][2].keys()
            for key, column in table.items():
                np.testing.assert_array_equal(column, often[kind][2][key], err_msg=f"{kind}.{key}")


def test_progress_is_told_every_256_reads(logs):
    _, both, _, _ = logs
    info = open_log(both)
    reads = sum(info.topics[f"/{name}/raw"].message_count for name in ("gx3", "phins", "adv"))
    told: list[float] = []
    read_channels(both, info, {"gx3": "gx3", "phins": "phins", "adv": "adv"}, progress=told.append)
    assert told == [256 * k / reads for k in range(1, reads // 256 + 1)]


def test_channels_and_columns_left_out_are_not_read(logs):
    _, _, stdbin, _ = logs
    full = load_log_arrays(stdbin)
    assert full.adv is not None and full.gx3.q_mu_to_w is not None
    lean = load_log_arrays(stdbin, adv=None, orientation=False)
    assert lean.adv is None and lean.gx3.q_mu_to_w is None
    np.testing.assert_array_equal(lean.gx3.t_s, full.gx3.t_s)
    np.testing.assert_array_equal(lean.gx3.gyro_radps, full.gx3.gyro_radps)
    np.testing.assert_array_equal(lean.phins.t_s, full.phins.t_s)
    np.testing.assert_array_equal(lean.phins.roll_rad, full.phins.roll_rad)
