"""Raw channels → disciplined samples: the ADV path (acq.adv_decode, acq.log_arrays) and the
windowed reader (acq.log_windows), on logs written byte for byte from the simulator.

Truth: the simulator's sample times and values. Every sample's disciplined time estimates its
earliest possible arrival, i.e. its true time + the host's base latency (DESIGN.md §4,
``host_base_latency_s`` = 2 ms, jitter on top); the ADV clock of the simulator is true time.
"""

import numpy as np
import pytest

from acq.adv_decode import AdvDecoder, AdvRows
from acq.errors import LogFileError
from acq.log_arrays import load_log_arrays
from acq.log_windows import iter_log_windows
from acq.mcap_log import LogWriter
from acq.mcap_read import topics
from acq.nortek_emulator import DEFAULT_BEAM2INST, VectorEmulator
from fusion.sim import simulate
from polecal.cli import main
from polecal.sim_log import write_sim_log


@pytest.fixture(scope="module")
def dive(tmp_path_factory):
    sim = simulate("dive", 150.0, 5)
    path = write_sim_log(sim, tmp_path_factory.mktemp("win") / "dive.mcap", phins_protocol="stdbin")
    return sim, path, load_log_arrays(path)


def _epoch(sim) -> float:
    return float(sim.phins.utc_s[0] - sim.phins.t_s[0])


def test_adv_samples_from_the_raw_channel_match_the_simulator(dive):
    sim, path, arrays = dive
    assert "/adv/raw" in topics(path)
    adv = arrays.adv
    assert len(adv) == len(sim.adv)
    # Velocity: the Vector's 1 mm/s counts (rounding: ≤ 0.5 mm/s); correlations rounded to 1 %.
    np.testing.assert_allclose(adv.vel_xyz_mps, sim.adv.vel_xyz_mps, atol=5e-4 + 1e-9, rtol=0)
    np.testing.assert_allclose(adv.correlation_pct, np.clip(np.rint(sim.adv.correlation_pct), 0, 100))
    np.testing.assert_allclose(adv.pressure_dbar, sim.adv.pressure_dbar, atol=5e-4 + 1e-9, rtol=0)
    # Time: unwrapped count / 16 Hz, disciplined — true time + base latency, within 0.5 ms.
    late = adv.t_s - (sim.adv.t_s + _epoch(sim) + sim.params.host_base_latency_s)
    assert np.max(np.abs(late)) < 5e-4


def _adv_reads(sim, emulator, drop=(np.inf, -np.inf), reset_at=None):
    epoch = _epoch(sim)
    for t in np.unique(sim.host_time_s["adv"]):
        if reset_at is not None and t >= reset_at:
            emulator.reset(float(t))
            reset_at = None
        data = emulator.poll(float(t))
        if data and not drop[0] <= t < drop[1]:
            yield t + epoch, data


def test_count_unwrap_survives_a_gap_longer_than_the_wrap_period(dive):
    """40 s of reads lost (the 8-bit count wraps every 16 s at 16 Hz): the host-assisted unwrap
    still gives every later sample its true device time."""
    sim = dive[0]
    decoder = AdvDecoder()
    for t, data in _adv_reads(sim, VectorEmulator(sim.adv, rate_hz=16.0), drop=(50.0, 90.0)):
        decoder.feed(t, data)
    rows = decoder.decode(final=True)
    expected = sim.adv.t_s[(sim.adv.t_s < 49.9) | (sim.adv.t_s > 90.1)]
    kept = rows.t_dev_s[(rows.t_dev_s < 49.9) | (rows.t_dev_s > 90.1)]
    assert decoder.epochs == 1
    np.testing.assert_allclose(kept, expected[:len(kept)], atol=1e-9)
    assert abs(len(kept) - len(expected)) <= 2  # reads cut at the gap's edges


def test_a_power_cycle_starts_a_new_epoch(dive):
    sim = dive[0]
    decoder = AdvDecoder()
    parts = []
    for t, data in _adv_reads(sim, VectorEmulator(sim.adv, rate_hz=16.0), reset_at=70.0):
        decoder.feed(t, data)
        if decoder.buffered > 4096:  # decoded in pieces, as the windowed reader does
            parts.append(decoder.decode())
    rows = AdvRows.concatenate([*parts, decoder.decode(final=True)])
    assert len(parts) > 3
    assert decoder.epochs == 2
    back = np.flatnonzero(np.diff(rows.t_dev_s) < 0)
    assert len(back) == 1  # the count restarts at 0: device time goes back once
    assert rows.t_dev_s[back[0] + 1] == 0.0


def test_beam_velocities_are_turned_into_probe_xyz(dive):
    sim = dive[0]
    decoder = AdvDecoder()
    for t, data in _adv_reads(sim, VectorEmulator(sim.adv, rate_hz=16.0, coord_system="beam")):
        decoder.feed(t, data)
    rows = decoder.decode(final=True)
    # beam velocities are rounded to 1 mm/s counts: XYZ = T·beam is off by ≤ 0.5 mm/s · Σ|T_ij| per row
    T = np.asarray(DEFAULT_BEAM2INST) / 4096.0
    bound = 5e-4 * np.abs(T).sum(axis=1) + 1e-9
    err = np.abs(rows.vel_xyz_mps - sim.adv.vel_xyz_mps)
    assert np.all(err <= bound)
    assert np.all(err.max(axis=0) > 0.3 * bound)  # the rounding shows: it is the beam path


@pytest.mark.parametrize(("window_s", "margin_s"), [(20.0, 60.0), (25.0, 45.0)])
def test_windows_give_each_sample_once_as_the_whole_log_does(dive, window_s, margin_s):
    sim, path, arrays = dive
    windows = list(iter_log_windows(path, window_s=window_s, margin_s=margin_s))
    assert len(windows) >= 3
    for name, tol in (("gx3", 1e-4), ("phins", 2e-4), ("adv", 1e-4)):
        parts = [getattr(w, name) for w in windows if getattr(w, name) is not None]
        t = np.concatenate([p.t_s for p in parts])
        whole = getattr(arrays, name)
        assert len(t) == len(whole)
        assert np.all(np.diff(t) > 0)  # increasing across the seams
        # windowed fits see ≥ 60 s either side: the stamps agree with the whole-record fit
        assert np.max(np.abs(t - whole.t_s)) < tol
    gyro = np.concatenate([w.gx3.gyro_radps for w in windows])
    np.testing.assert_array_equal(gyro, arrays.gx3.gyro_radps)
    vel = np.concatenate([w.phins.vel_ned_mps for w in windows])
    np.testing.assert_array_equal(vel, arrays.phins.vel_ned_mps)
    assert all(w.phins_has_rates for w in windows)
    # and against the simulator: GX3 stamps are true validity + base latency, within 0.5 ms
    t = np.concatenate([w.gx3.t_s for w in windows])
    late = t - (sim.gx3.t_s + _epoch(sim) + sim.params.host_base_latency_s)
    assert np.max(np.abs(late)) < 5e-4


def test_a_span_starts_reading_from_the_index(dive):
    _, path, arrays = dive
    t0 = arrays.gx3.t_s[0]
    span = (t0 + 40.0, t0 + 70.0)
    windows = list(iter_log_windows(path, window_s=20.0, span=span))
    t = np.concatenate([w.gx3.t_s for w in windows])
    inside = arrays.gx3.t_s[(arrays.gx3.t_s >= span[0]) & (arrays.gx3.t_s <= span[1])]
    assert abs(len(t) - len(inside)) <= 1
    assert t[0] >= span[0] and t[-1] <= span[1]
    n = min(len(t), len(inside))
    assert np.max(np.abs(t[:n] - inside[:n])) < 2e-4 or np.max(np.abs(t[-n:] - inside[-n:])) < 2e-4


def test_a_log_without_raw_channels_is_refused(tmp_path):
    path = tmp_path / "empty.mcap"
    with LogWriter(path, fsync=False) as log:
        log.write_config({"x": 1}, 1)
    with pytest.raises(LogFileError, match="none of /gx3/raw"):
        list(iter_log_windows(path))


def test_simulate_writes_all_three_devices(tmp_path, capsys):
    out = tmp_path / "x.mcap"
    assert main(["simulate", "--scenario", "dive", "--duration", "20", "--out", str(out)]) == 0
    capsys.readouterr()
    present = topics(out)
    assert {"/gx3/raw", "/phins/raw", "/adv/raw"} <= set(present)
    assert len(load_log_arrays(out).adv) == 20 * 16 + 1
