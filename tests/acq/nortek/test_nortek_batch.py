"""Nortek batch decoder: the same records, statistics and values as the streaming framer."""


import numpy as np
import pytest

from acq.nortek.batch import decode_capture, record_dtype
from acq.nortek.codec import VelocityContext, checksum, encode
from acq.nortek.framer import NortekFramer
from acq.nortek.table import RECORDS
from tests.paths import TEST_DATA

DATA = TEST_DATA / "nortek"
IMU = (DATA / "vector_data_imu01_slice.bin").read_bytes()
BURST = (DATA / "vector_burst_mode01.VEC").read_bytes()
OOI = (DATA / "ooi_vector_records.bin").read_bytes()
TABLES = ("velocity", "system", "imu")


def framer_frames(data, context=None):
    framer = NortekFramer(context)
    return framer.feed(data) + framer.flush(), framer


def assert_same(data, context=None):
    frames, framer = framer_frames(data, context)
    cap = decode_capture(data, context)
    assert cap.stats == framer.stats and cap.context == framer.context
    for kind in TABLES:
        rows = [f for f in frames if f.message.type == kind]
        table = getattr(cap, kind)
        assert table["offset"].tolist() == [f.offset for f in rows]
        for row, f in zip(table, rows, strict=True):
            for key, value in f.message.fields.items():
                if key == "ahrs_checksum_ok":
                    value = {True: 1, False: 0, None: -1}[value]
                assert np.array_equal(row[key], value), (kind, f.offset, key, row[key], value)
            if kind == "imu":  # what the variant lacks is NaN (ticks −1)
                for key in set(table.dtype.names) - set(f.message.fields) - {"offset"}:
                    assert (row[key] == -1).all() if key == "ticks" else np.isnan(row[key]).all(), key
            if kind == "velocity":
                assert row["vel_counts"].tolist() == f.message.raw["vel"].tolist()
    others = [f for f in frames if f.message.type not in TABLES]
    assert [(f.offset, f.raw, f.message) for f in cap.frames] == [
        (f.offset, f.raw, f.message) for f in others]
    return cap


def reseal(record: bytearray) -> bytes:
    record[-2:] = checksum(record[:-2]).to_bytes(2, "little")
    return bytes(record)


def test_record_dtypes_match_the_table():
    for r in RECORDS.values():
        if r.length is not None:
            assert record_dtype(r.id).itemsize == r.length


def test_real_files():
    cap = assert_same(IMU + BURST + OOI)
    assert (len(cap.velocity), len(cap.system), len(cap.imu)) == (97 + 90 + 1, 4 + 9 + 1, 97)
    assert set(cap.imu["ahrs_checksum_ok"].tolist()) == {1}


@pytest.mark.parametrize("seed", range(4))
def test_corrupted_streams(seed):
    rng = np.random.default_rng(seed)
    data = np.frombuffer(IMU + BURST, np.uint8).copy()
    hit = rng.random(len(data)) < 0.01
    data[hit] = rng.integers(0, 256, hit.sum())
    cut = rng.integers(1, len(data))
    assert_same(data[:cut].tobytes() + bytes(rng.integers(0, 256, 50, dtype=np.uint8)))


def test_every_imu_variant_and_undecodable_ones_with_context_changes():
    parts = [encode("velocity", vel=[100, 200, 300], count=1)]
    values = {0xCC: {"mag_gauss": [0.1, 0.2, 0.3], "ticks": 1000, "M": np.eye(3) * 0.5},
              0xC3: {"delta_angle_rad": [0.001, 0.0, -0.002], "orientation_matrix": np.eye(3)},
              0xD2: {"stab_accel_mps2": [0.0, 0.0, -9.8], "ticks": 2000},
              0xD3: {"delta_velocity_mps": [0.01, 0.02, -0.098], "mag_gauss": [0.2, 0.0, 0.4], "ticks": 3000}}
    for i, (ahrs, v) in enumerate(values.items()):
        parts.append(encode("imu", ensemble_count=i, ahrs_id=ahrs, **v))
    bad = bytearray(encode("imu", ensemble_count=9, ahrs_id=0xCC, ticks=5))
    bad[-3] ^= 0xFF
    parts.append(reseal(bad))  # AHRS checksum fails, the Nortek one passes
    parts.append(encode("imu", ensemble_count=10, ahrs_id=0x42, payload=bytes(40)))
    parts.append(encode("user_config", vel_scale_mm=0.1, coord_system="enu", avg_interval=8))
    parts.append(encode("velocity", vel=[100, 200, 300], count=2))
    cap = assert_same(b"".join(parts), VelocityContext(1.0, "xyz"))
    assert cap.imu["ahrs_checksum_ok"].tolist() == [1, -1, 1, 1, 0, -1]
    assert cap.imu["ahrs_type"].tolist()[-1] == "unknown"
    assert cap.velocity["coord_system"].tolist() == ["xyz", "enu"]
    assert np.allclose(cap.velocity["vel_mps"], [[0.1, 0.2, 0.3], [0.01, 0.02, 0.03]], rtol=0, atol=1e-12)


def test_empty_and_garbage_only():
    for data in (b"", bytes(range(256)) * 3):
        cap = assert_same(data)
        assert len(cap.velocity) == len(cap.system) == len(cap.imu) == 0
        assert cap.stats.skipped_bytes == len(data)
