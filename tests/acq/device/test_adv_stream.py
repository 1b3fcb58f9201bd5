"""AdvStream: the Nortek Vector's port → /adv/* samples with count-based device times.

Expected values come from the public vectors' README / expected JSON (tests/data/nortek) and
from closed forms (t = unwrapped count / fs), not from the code under test.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from acq.device.adv_stream import AdvStream
from acq.device.streams import make_stream
from acq.log.capture import Capture
from acq.log.schemas import SCHEMAS, schema_name_for_topic
from acq.nortek.codec import encode
from acq.nortek.emulator import VectorEmulator
from acq.samples import AdvSamples
from tests.paths import TEST_DATA

DATA = TEST_DATA / "nortek"


def _expected(name: str) -> dict:
    return json.loads((DATA / name).read_text())


def _by_topic(samples, topic):
    return [s for s in samples if s.topic == topic]


def _velocity_record(count: int, vel=(0, 0, 0)) -> bytes:
    return encode("velocity", count=count, vel=vel)


# -- public vectors ---------------------------------------------------------------------------
def test_ooi_records_use_the_user_configuration_in_force():
    samples = AdvStream().feed((DATA / "ooi_vector_records.bin").read_bytes())
    configs = _by_topic(samples, "/adv/config")
    assert [s.payload["type"] for s in configs] == ["hardware_config", "head_config", "user_config",
                                                     "velocity_header"]
    assert all(s.t_dev_s is None for s in configs)
    (vel,) = _by_topic(samples, "/adv/velocity")
    fs = 512 / 60  # README: avg interval 60 → 8.53 Hz
    assert vel.payload["fs_hz"] == pytest.approx(fs)
    # README: counts −4023, −2239, 803 with Mode bit 4 set (0.1 mm/s per count), XYZ; pressure count 4239
    assert vel.payload["coord_system"] == "xyz"
    np.testing.assert_allclose(vel.payload["vel_mps"], [-0.4023, -0.2239, 0.0803], atol=1e-12)
    np.testing.assert_allclose(vel.payload["vel_xyz_mps"], [-0.4023, -0.2239, 0.0803], atol=1e-12)
    assert list(vel.payload["amp_counts"]) == [48, 49, 50] and list(vel.payload["corr_pct"]) == [18, 9, 24]
    assert vel.payload["pressure_dbar"] == pytest.approx(4.239)
    count = _expected("ooi_vector_records.expected.json")["records"][3]["decoded"]["count"]
    assert vel.payload["count"] == count and vel.t_dev_s == pytest.approx(count / fs)
    (system,) = _by_topic(samples, "/adv/system")
    # README: battery 148 (0.1 V), sound speed 15228 (0.1 m/s), heading 1155, pitch 275, roll −307 (0.1°)
    assert system.payload["battery_v"] == pytest.approx(14.8)
    assert system.payload["sound_speed_mps"] == pytest.approx(1522.8)
    np.testing.assert_allclose([system.payload[k] for k in ("heading_rad", "pitch_rad", "roll_rad")],
                               np.radians([115.5, 27.5, -30.7]))
    assert system.t_dev_s is None  # a velocity header came after the velocity record: a new epoch, no time yet


def test_whoi_records_and_a_count_that_goes_back_is_a_reset():
    records = [r["decoded"] for r in _expected("whoi_vector_records.expected.json")["records"]]
    stream = AdvStream(fs_hz=16.0)
    samples = stream.feed((DATA / "whoi_vector_records.bin").read_bytes())
    vel = _by_topic(samples, "/adv/velocity")
    assert [s.payload["count"] for s in vel] == [194, 114] == [r["count"] for r in records[:2]]
    for s, r in zip(vel, records, strict=False):
        np.testing.assert_allclose(s.payload["vel_mps"], r["vel_m_s"], atol=1e-12)
        assert s.payload["coord_system"] == "unknown" and "vel_xyz_mps" not in s.payload
    # 194 → 114 goes back by 80 counts (less than half the u8 range): not a wrap but a restart
    assert [s.reset for s in vel] == [False, True]
    assert [s.t_dev_s for s in vel] == [194 / 16, 114 / 16]
    (system,) = _by_topic(samples, "/adv/system")
    # README: 14.7 V, 1500.0 m/s, heading 299.8°, pitch −2.5°, roll −20.7°, 23.55 °C
    assert system.payload["battery_v"] == pytest.approx(14.7)
    assert system.payload["temperature_c"] == pytest.approx(23.55)
    np.testing.assert_allclose([system.payload[k] for k in ("heading_rad", "pitch_rad", "roll_rad")],
                               np.radians([299.8, -2.5, -20.7]))
    assert system.t_dev_s == pytest.approx(115 / 16)  # it precedes the next velocity record


def test_imu_slice_velocity_and_imu_share_the_ensemble_time():
    expected = _expected("vector_data_imu01_slice.expected.json")["records"]
    stream = AdvStream(fs_hz=32.0, coord_system="xyz")  # README: 32 Hz, XYZ, 1 mm/s (no config in the slice)
    data = (DATA / "vector_data_imu01_slice.bin").read_bytes()
    samples = [s for i in range(0, len(data), 100) for s in stream.feed(data[i:i + 100])]
    vel, imu = _by_topic(samples, "/adv/velocity"), _by_topic(samples, "/adv/imu")
    assert len(vel) == len(imu) == 97 and len(_by_topic(samples, "/adv/system")) == 4
    exp_vel = [r["decoded"] for r in expected if r["id"] == "0x10"]
    exp_imu = [r["decoded"] for r in expected if r["id"] == "0x71"]
    np.testing.assert_allclose([s.payload["vel_xyz_mps"] for s in vel], [r["vel_m_s"] for r in exp_vel], atol=1e-12)
    counts = np.array([r["count"] for r in exp_vel])
    np.testing.assert_allclose([s.t_dev_s for s in vel], counts / 32.0)  # no wrap in the slice
    assert not any(s.reset for s in vel)
    np.testing.assert_allclose([s.t_dev_s for s in imu], [s.t_dev_s for s in vel])
    np.testing.assert_allclose([s.payload["accel_mps2"] for s in imu],
                               np.array([r["accel_g_ms_frame"] for r in exp_imu]) * 9.80665, rtol=1e-6)
    np.testing.assert_allclose([s.payload["gyro_radps"] for s in imu], [r["angrt_rad_s_ms_frame"] for r in exp_imu],
                               rtol=1e-6)
    assert [s.payload["ticks"] for s in imu] == [r["timer_le_u32"] for r in exp_imu]


def test_burst_mode_file_one_epoch_per_burst():
    expected = _expected("vector_burst_mode01.expected.json")
    samples = AdvStream().feed((DATA / "vector_burst_mode01.VEC").read_bytes())
    vel = _by_topic(samples, "/adv/velocity")
    upstream = expected["upstream_asserted"]
    assert len(vel) == upstream["n_ensembles"] == 90
    np.testing.assert_allclose(np.array([s.payload["vel_mps"] for s in vel]).T, upstream["variables"]["vel"]["values"],
                               atol=1e-6)
    assert all(s.payload["fs_hz"] == upstream["attributes"]["fs"] == 32.0 for s in vel)
    # each burst: a velocity header, then counts 0–9: a new epoch that restarts at 0 s
    assert [s.reset for s in vel] == ([False] * 10 + ([True] + [False] * 9) * 8)
    np.testing.assert_allclose([s.t_dev_s for s in vel], np.tile(np.arange(10) / 32.0, 9))


def test_capture_detects_a_nortek_file():
    capture = Capture(DATA / "vector_burst_mode01.VEC")
    assert capture.protocol == "nortek"
    types = [f.message.type for _, f in capture.frames()]
    counts = _expected("vector_burst_mode01.expected.json")["summary"]["record_counts"]
    assert types.count("velocity") == counts["0x10"] and types.count("system") == counts["0x11"]
    assert types.count("velocity_header") == counts["0x12"]


# -- count unwrap and resets -------------------------------------------------------------------
def test_count_wraps_at_256_into_a_continuous_time():
    stream = make_stream("adv", "adv", fs_hz=64.0)
    data = b"".join(_velocity_record(n % 256) for n in range(700))
    samples = stream.feed(data)
    np.testing.assert_allclose([s.t_dev_s for s in samples], np.arange(700) / 64.0)
    assert not any(s.reset for s in samples)
    assert {s.schema for s in samples} == {"polecal.nortek.Velocity"}


def test_dropped_records_keep_the_time_of_the_counts():
    counts = [250, 251, 254, 3, 4]  # records lost on the line, across the wrap
    samples = AdvStream(fs_hz=16.0).feed(b"".join(_velocity_record(c) for c in counts))
    np.testing.assert_allclose([s.t_dev_s for s in samples], np.array([250, 251, 254, 259, 260]) / 16.0)


def test_power_up_records_after_data_begin_a_new_epoch():
    stream = AdvStream(fs_hz=16.0)
    first = stream.feed(b"".join(_velocity_record(c) for c in range(200, 210)))
    header = encode("velocity_header", clock_s=1.7e9, n_records=0)
    after = stream.feed(header + b"".join(_velocity_record(c) for c in range(3)))
    vel = _by_topic(after, "/adv/velocity")
    assert not any(s.reset for s in first)
    # 209 → 0 alone would read as a wrap (forward by 47 counts); the header says the instrument restarted
    assert [s.reset for s in vel] == [True, False, False]
    np.testing.assert_allclose([s.t_dev_s for s in vel], np.arange(3) / 16.0)


def test_reconnect_begins_a_new_epoch():
    stream = AdvStream(fs_hz=16.0)
    stream.feed(b"".join(_velocity_record(c) for c in range(10)))
    info = stream.on_connect(None, lambda *_: None)
    assert info["listen_only"] is True and info["configured"] is False
    (s,) = stream.feed(_velocity_record(100))
    assert s.reset and s.t_dev_s == 100 / 16.0


def test_user_configuration_sets_rate_and_coordinates():
    stream = AdvStream()
    config = encode("user_config", avg_interval=8, coord_system="beam", vel_scale_mm=0.1, n_beams=3)
    samples = stream.feed(config + _velocity_record(5, (1000, -2000, 3000)))
    (vel,) = _by_topic(samples, "/adv/velocity")
    assert vel.payload["fs_hz"] == 64.0 and vel.t_dev_s == 5 / 64.0  # 512 / 8
    assert vel.payload["coord_system"] == "beam"
    np.testing.assert_allclose(vel.payload["vel_mps"], [0.1, -0.2, 0.3])
    assert "vel_xyz_mps" not in vel.payload  # beam without a head configuration's T


def test_beam_velocity_becomes_probe_xyz_with_the_head_matrix():
    rng = np.random.default_rng(3)
    n = 40
    truth = AdvSamples(t_s=np.arange(n) / 16.0, vel_xyz_mps=rng.uniform(-0.8, 0.8, (n, 3)),
                       correlation_pct=np.full((n, 3), 90.0), pressure_dbar=np.full(n, 12.0))
    emulator = VectorEmulator(truth, rate_hz=16.0, coord_system="beam")
    stream = AdvStream()
    vel = _by_topic(stream.feed(emulator.poll(10.0)), "/adv/velocity")
    assert len(vel) == n and all(s.payload["coord_system"] == "beam" for s in vel)
    got = np.array([s.payload["vel_xyz_mps"] for s in vel])
    # beam counts are rounded to 1 mm/s: the XYZ error is at most ½ mm/s × the row sums of |T|
    t = np.array([[10905, -5437, -5461], [14, 9497, -9509], [1400, 1411, 1417]]) / 4096.0
    bound = 0.5e-3 * np.abs(t).sum(axis=1)
    assert np.all(np.abs(got - truth.vel_xyz_mps) <= bound + 1e-12)


def test_corrupted_bytes_are_skipped_and_counted():
    good = b"".join(_velocity_record(c) for c in range(20))
    bad = bytearray(good)
    bad[24 * 5 + 10] ^= 0xFF  # record 5's velocity bytes
    stream = AdvStream()
    samples = stream.feed(bytes(bad))
    assert [s.payload["count"] for s in samples] == [c for c in range(20) if c != 5]
    assert stream.stats.bad_checksums >= 1 and stream.stats.skipped_bytes >= 24


def test_imu_records_without_values_are_not_published():
    good = encode("imu", ensemble_count=7)
    damaged = bytearray(good)
    damaged[20] ^= 0x01  # inside the GX3 reply: its own checksum fails, the Nortek one is mended below
    body = bytes(damaged[:-2])
    damaged[-2:] = ((0xB58C + sum(int.from_bytes(body[i:i + 2], "little") for i in range(0, len(body), 2)))
                    & 0xFFFF).to_bytes(2, "little")
    unknown = encode("imu", ensemble_count=7, ahrs_id=0xD5, payload=bytes(40))
    stream = AdvStream()
    samples = stream.feed(_velocity_record(7) + good + bytes(damaged) + unknown)
    assert [s.topic for s in samples] == ["/adv/velocity", "/adv/imu"]
    assert samples[1].t_dev_s == samples[0].t_dev_s == 7 / 16.0
    assert stream.stats.frames["imu"] == 3


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="fs_hz"):
        AdvStream(fs_hz=0)
    with pytest.raises(ValueError, match="coord_system"):
        AdvStream(coord_system="ned")
    with pytest.raises(ValueError, match="vel_scale_mm"):
        AdvStream(vel_scale_mm=10)


def test_adv_topics_have_schemas():
    for topic in ("/adv/system", "/adv/imu", "/adv/config"):
        assert schema_name_for_topic(topic) in SCHEMAS
    assert "polecal.nortek.Velocity" in SCHEMAS
