"""Raw channels → disciplined samples: the ADV path (acq.nortek.adv_decode, acq.log.arrays) and the
windowed reader (acq.log.windows), on logs written byte for byte from the simulator.

Truth: the simulator's sample times and values. Every sample's disciplined time estimates its
earliest possible arrival, i.e. its true time + the host's base latency (DESIGN.md §4,
``host_base_latency_s`` = 2 ms, jitter on top); the ADV clock of the simulator is true time.
"""

import multiprocessing

import numpy as np
import pytest

from acq.errors import LogFileError
from acq.gx3.batch import encode_frames
from acq.link.faults import FaultInjector, FaultPlan
from acq.log.arrays import load_log_arrays
from acq.log.reader import iter_messages, open_log, topics
from acq.log.windows import (
    Gx3BatchDecoder,
    PhinsBatchDecoder,
    _Clocked,
    _Gx3StreamDecoder,
    _PhinsStreamDecoder,
    iter_log_windows,
)
from acq.log.writer import LogWriter
from acq.mip.batch import encode_imu
from acq.nortek.adv_decode import AdvDecoder, AdvRows
from acq.nortek.emulator import DEFAULT_BEAM2INST, VectorEmulator
from calib import frames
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


def _assert_same_windows(windows, others, *fields: tuple[str, str]) -> None:
    """Each (device, field) of the windows equal, window by window."""
    for a, b in zip(windows, others, strict=True):
        for device, name in fields:
            np.testing.assert_array_equal(getattr(getattr(a, device), name), getattr(getattr(b, device), name))


def test_a_span_of_a_log_without_statistics_is_read_by_scanning_the_same(dive, tmp_path):
    """A log another tool wrote without summary statistics has no usable index: a span is then
    read by scanning every chunk (acq.log.reader.iter_message_columns), with the same result."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    _, path, arrays = dive
    bare = tmp_path / "no_statistics.mcap"
    with open(path, "rb") as src, open(bare, "wb") as dst:
        writer = Writer(dst, use_statistics=False)
        writer.start(profile="polecal", library="another tool")
        ids = {}
        for schema, channel, message in make_reader(src).iter_messages(log_time_order=False):
            if channel.id not in ids:
                schema_id = writer.register_schema(schema.name, schema.encoding, schema.data) if schema else 0
                ids[channel.id] = writer.register_channel(channel.topic, channel.message_encoding, schema_id,
                                                          channel.metadata)
            writer.add_message(ids[channel.id], message.log_time, message.data, message.publish_time,
                               message.sequence)
        writer.finish()
    assert not open_log(bare).indexed and open_log(path).indexed
    t0 = arrays.gx3.t_s[0]
    span = (t0 + 40.0, t0 + 70.0)
    scanned = list(iter_log_windows(bare, window_s=20.0, span=span))
    seeked = list(iter_log_windows(path, window_s=20.0, span=span))
    assert len(scanned) == len(seeked) >= 2
    _assert_same_windows(scanned, seeked, ("gx3", "t_s"), ("gx3", "accel_mps2"), ("phins", "vel_ned_mps"))


def test_windows_read_in_a_child_process_are_the_same(dive):
    _, path, _ = dive
    here = list(iter_log_windows(path, window_s=40.0))
    there = list(iter_log_windows(path, window_s=40.0, background=True))
    assert len(here) == len(there) >= 3
    _assert_same_windows(here, there, ("gx3", "t_s"), ("phins", "accel_b_mps2"), ("adv", "vel_xyz_mps"))
    early = iter_log_windows(path, window_s=40.0, background=True)
    readers = [p for p in multiprocessing.active_children() if p.name == "polecal-log-reader"]
    assert readers and readers[0].is_alive()  # reading before the first window is asked for
    assert next(early).index == 0
    early.close()  # a consumer that stops early ends the reader
    assert not readers[0].is_alive()
    never = iter_log_windows(path, window_s=40.0, background=True)
    reader = [p for p in multiprocessing.active_children() if p.name == "polecal-log-reader"][0]
    never.close()  # even before its first window
    assert not reader.is_alive()


def _gx3_spans(windows):
    """A consumer's first step on each window (``then``), one window behind as fuse's alignment is:
    (index, samples, first and last time) of each window but the last, then the next one's first time."""
    before = None
    for window in windows:
        if before is not None:
            yield before.index, len(before.gx3), float(before.gx3.t_s[0]), float(window.gx3.t_s[0])
        before = window


def test_then_runs_where_the_windows_are_made_and_gives_its_items(dive):
    """iter_log_windows(then=f) gives the items of f(windows), the same from the reading child (where f
    runs) as in this process, and the same as f of the plain windows."""
    _, path, _ = dive
    plain = list(_gx3_spans(iter(list(iter_log_windows(path, window_s=40.0)))))
    here = list(iter_log_windows(path, window_s=40.0, then=_gx3_spans))
    there = list(iter_log_windows(path, window_s=40.0, background=True, then=_gx3_spans))
    assert here == there == plain and len(plain) >= 2
    assert all(first < later for _, _, first, later in plain)


def test_a_sample_without_device_time_host_stamps_its_windows_and_the_clock_resumes_after_it():
    """A device sample without a device time (an NMEA epoch that lost its time sentence) makes the
    windows whose buffer holds it host-stamped, as the whole-record reader does; once it has left
    the buffer the segmentation pass starts afresh there (acq.clock.discipline.OfflineDiscipline
    ``start``) and the stamps are disciplined again: every sample once, in order."""
    from acq.clock.discipline import discipline_offline

    rng = np.random.default_rng(0)
    n = 100 * 900
    true = np.arange(n) * 0.01
    host = 1000.0 + true + 2e-3 + rng.exponential(3e-4, n)
    dev = true * (1 + 20e-6)
    dev[500] = np.nan
    clocked = _Clocked()
    clocked.add(host, dev, {"row": np.arange(n)})
    rows, stamps, end = [], [], 1000.0 + 180.0
    while True:
        final = end > host[-1]
        t, table = clocked.take(end, 60.0, final)
        rows.append(table["row"] if len(t) else np.empty(0, int))
        stamps.append(t)
        if final:
            break
        end += 180.0
    np.testing.assert_array_equal(np.concatenate(rows), np.arange(n))
    t = np.concatenate(stamps)
    assert np.all(np.diff(t) > 0)
    later = slice(100 * 300, n)  # windows whose buffers no longer hold the sample: disciplined
    clean = discipline_offline(dev[501:], host[501:]).t_s[later.start - 501:]
    assert np.max(np.abs(t[later] - clean)) < 50e-6
    assert np.max(np.abs(t[later] - host[later])) > 1e-4  # not the host times


def test_windows_without_the_gx3_orientation_are_otherwise_the_same(dive):
    """``orientation=False`` (what `polecal fuse` reads) leaves out the GX3's own orientation alone."""
    _, path, arrays = dive
    assert arrays.gx3.q_mu_to_w is not None  # the log has the GX3's matrices
    full = list(iter_log_windows(path, window_s=40.0))
    bare = list(iter_log_windows(path, window_s=40.0, orientation=False))
    assert len(full) == len(bare) >= 3
    for a, b in zip(full, bare, strict=True):
        assert a.gx3.q_mu_to_w is not None and b.gx3.q_mu_to_w is None
        np.testing.assert_array_equal(a.gx3.t_s, b.gx3.t_s)
        np.testing.assert_array_equal(a.gx3.gyro_radps, b.gx3.gyro_radps)
        np.testing.assert_array_equal(a.phins.t_s, b.phins.t_s)


def test_a_damaged_log_is_reported_from_the_reader_process(dive, tmp_path):
    _, path, _ = dive
    data = bytearray(path.read_bytes())
    data[len(data) // 2:len(data) // 2 + 64] = bytes(64)  # inside a chunk: its CRC fails
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    for background in (False, True):
        windows = iter_log_windows(damaged, background=background)  # the file itself looks complete
        with pytest.raises(LogFileError, match="damaged.mcap is damaged: the CHUNK record"):
            list(windows)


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


# -- the batch decoders (default) against the live streams fed read by read (batch=False) ----------


def assert_same_windows(path, **options):
    """Batch and stream paths give the same windows: every sample, value, device-disciplined stamp."""
    batch = list(iter_log_windows(path, batch=True, **options))
    stream = list(iter_log_windows(path, batch=False, **options))
    assert len(batch) == len(stream) >= 1
    counts = {"gx3": 0, "phins": 0, "adv": 0}
    for a, b in zip(batch, stream, strict=True):
        assert (a.index, a.start_s, a.end_s, a.phins_has_rates) == (b.index, b.start_s, b.end_s, b.phins_has_rates)
        for name in counts:
            x, y = getattr(a, name), getattr(b, name)
            assert (x is None) == (y is None), name
            if x is None:
                continue
            counts[name] += len(x)
            for key in x.__dataclass_fields__:
                u, v = getattr(x, key), getattr(y, key)
                assert (u is None) == (v is None), (name, key)
                if u is not None:
                    np.testing.assert_array_equal(u, v, err_msg=f"{name}.{key}, window {a.index}")
    return counts


def assert_same_decoding(path, device: str, every: int = 700) -> int:
    """The batch decoder of ``device`` gives the samples the live stream gives read by read — host
    stamps (the read that returned each frame), device times, values — decoded every ``every`` reads."""
    batch, stream = (Gx3BatchDecoder(), _Gx3StreamDecoder("gx3")) if device == "gx3" \
        else (PhinsBatchDecoder(), _PhinsStreamDecoder("phins"))
    parts: dict[str, list] = {"batch": [], "stream": []}
    for i, m in enumerate(iter_messages(path, topics=[f"/{device}/raw"])):
        batch.feed(m.log_time * 1e-9, m.data)
        stream.feed(m.log_time * 1e-9, m.data)
        if i % every == every - 1:
            parts["batch"].append(batch.decode())
            parts["stream"].append(stream.decode())
    parts["batch"].append(batch.decode(final=True))
    parts["stream"].append(stream.decode(final=True))
    a, b = ([np.concatenate([p[j] for p in parts[k]]) for j in (0, 1)] for k in ("batch", "stream"))
    np.testing.assert_array_equal(a[0], b[0], err_msg="host stamps")
    np.testing.assert_array_equal(a[1], b[1], err_msg="device times")
    for key in parts["batch"][0][2]:
        np.testing.assert_array_equal(np.concatenate([p[2][key] for p in parts["batch"]]),
                                      np.concatenate([p[2][key] for p in parts["stream"]]), err_msg=key)
    return len(a[0])


def _rewrite(src, dst, gx3_reads=None, damage: FaultPlan | None = None, split: float = 0.0, seed: int = 0):
    """Copy the raw channels of ``src`` to ``dst``: GX3 reads replaced by ``gx3_reads`` (in order),
    each device's bytes through a :class:`acq.link.faults.FaultInjector`, and a fraction ``split`` of
    the reads cut in two at a random byte (the second part read 0.3 ms later)."""
    rng = np.random.default_rng(seed)
    injectors: dict[str, FaultInjector] = {}
    k = 0
    with LogWriter(dst, overwrite=True, fsync=False) as log:
        for m in iter_messages(src, topics=["/gx3/raw", "/phins/raw", "/adv/raw"]):
            device, data = m.channel.topic.split("/")[1], m.data
            if device == "gx3" and gx3_reads is not None:
                data, k = gx3_reads[k], k + 1
            if damage is not None:
                plan = FaultPlan(**{**damage.__dict__, "seed": damage.seed + len(injectors)})
                data = injectors.setdefault(device, FaultInjector(plan)).apply(data, m.log_time * 1e-9)
            if not data:
                continue
            if len(data) > 1 and rng.random() < split:
                cut = int(rng.integers(1, len(data)))
                log.write_raw(device, data[:cut], m.log_time)
                log.write_raw(device, data[cut:], m.log_time + 300_000)
            else:
                log.write_raw(device, data, m.log_time)
    return dst


def _gx3_reads(sim, packets: list[bytes]) -> list[bytes]:
    """One read per GX3 host time of the simulator (as polecal.sim_log groups them)."""
    host = sim.host_time_s["gx3"]
    bounds = [0, *(np.flatnonzero(np.diff(host) > 0) + 1), len(host)]
    return [b"".join(packets[a:b]) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def _ticks_with_reset(sim, at_s: float) -> np.ndarray:
    """The GX3 timer, restarted at 1000 ticks at ``at_s`` (a device reset: the timer goes back)."""
    ticks = sim.gx3.ticks.astype(np.int64).copy()
    i = int(np.searchsorted(sim.gx3.t_s, at_s))
    ticks[i:] = ticks[i:] - ticks[i] + 1000
    return ticks.astype(np.uint32)


def _matrices(sim) -> np.ndarray:
    """v_μ = M·v_NED per sample, as polecal.sim_log writes them (reference/gx3.md §1.2)."""
    q = sim.gx3.q_mu_to_w if sim.gx3.q_mu_to_w is not None else sim.gx3_clean.q_mu_to_w
    return np.transpose(frames.quat_to_matrix(q), (0, 2, 1))


def _mag(sim) -> np.ndarray:
    return sim.gx3.mag_gauss if sim.gx3.mag_gauss is not None else np.zeros_like(sim.gx3.gyro_radps)


@pytest.mark.parametrize("window_s", [20.0, 180.0])
def test_batch_decoding_equals_the_live_streams(dive, window_s):
    _, path, _ = dive
    counts = assert_same_windows(path, window_s=window_s, margin_s=30.0)
    assert counts["gx3"] > 14_000 and counts["phins"] > 2_900 and counts["adv"] > 2_300


def test_batch_decoding_equals_the_live_streams_on_damaged_reads(dive, tmp_path):
    """Lost and flipped bytes, garbage bursts (false headers: frames held until they are decided),
    stalls and reads cut mid-frame: the framers' resynchronisation and the stamps agree."""
    sim, path, _ = dive
    g = sim.gx3
    single = encode_frames("accel_rate_mag_orient", accel_mps2=g.accel_mps2, gyro_radps=g.gyro_radps,
                           mag_gauss=_mag(sim), orientation_matrix=_matrices(sim), ticks=_ticks_with_reset(sim, 70.0))
    size = len(single) // len(g.t_s)
    packets = [single[i:i + size] for i in range(0, len(single), size)]
    plan = FaultPlan(drop=1e-3, flip=1e-3, garbage=5.0, stall=0.05)
    for seed in (1,):
        damaged = _rewrite(path, tmp_path / f"damaged{seed}.mcap", _gx3_reads(sim, packets),
                           FaultPlan(**{**plan.__dict__, "seed": seed}), split=0.5, seed=seed)
        counts = assert_same_windows(damaged, window_s=25.0, margin_s=30.0)
        assert 0.7 * len(g.t_s) < counts["gx3"] < len(g.t_s)  # ≈ 15 % of the 79-byte frames damaged
        assert assert_same_decoding(damaged, "gx3") == counts["gx3"]
        assert assert_same_decoding(damaged, "phins") == counts["phins"]


def test_batch_decoding_equals_the_live_streams_for_a_mip_gx3(dive, tmp_path):
    """A GX3 speaking MIP (detected from the bytes), with a timer reset and damage."""
    sim, path, _ = dive
    g = sim.gx3
    rows = encode_imu([0x04, 0x05, 0x06, 0x09, 0x0E], {
        "accel_mps2": g.accel_mps2, "gyro_radps": g.gyro_radps, "mag_gauss": _mag(sim),
        "orientation_matrix": _matrices(sim), "ticks": _ticks_with_reset(sim, 100.0)})
    reads = _gx3_reads(sim, [r.tobytes() for r in rows])
    clean = _rewrite(path, tmp_path / "mip.mcap", reads)
    assert assert_same_windows(clean, window_s=30.0, margin_s=30.0)["gx3"] == len(g.t_s)  # those held to detect too
    damaged = _rewrite(path, tmp_path / "mip_damaged.mcap", reads, FaultPlan(drop=1e-3, flip=1e-3, garbage=5.0),
                       split=0.5, seed=3)
    assert assert_same_windows(damaged, window_s=30.0, margin_s=30.0)["gx3"] > 0.7 * len(g.t_s)
    assert assert_same_decoding(damaged, "gx3") > 0.7 * len(g.t_s)


def test_batch_decoding_equals_the_live_streams_for_nmea_and_stdbin_on_one_port(tmp_path):
    sim = simulate("dive", 60.0, 6)
    path = write_sim_log(sim, tmp_path / "both.mcap", phins_protocol="both")
    assert assert_same_windows(path, window_s=20.0, margin_s=20.0)["phins"] > 1_100
    damaged = _rewrite(path, tmp_path / "both_damaged.mcap", damage=FaultPlan(drop=1e-3, flip=1e-3, garbage=5.0),
                       split=0.5, seed=4)
    assert assert_same_windows(damaged, window_s=20.0, margin_s=20.0)["phins"] > 800
    assert assert_same_decoding(damaged, "phins", every=300) > 800
