"""MCAP log writer and reader: round trips checked with the mcap library's own reader.

The mcap package's SeekingReader/NonSeekingReader (with CRC validation) is the independent
implementation here: every file the writer produces must read back through it, and the
polecal reader must read files the mcap Writer produced with other options.
"""

from __future__ import annotations

import errno
import io
import json
import os
import random
import threading

import numpy as np
import pytest
import zstandard
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, IndexType, Writer

import acq.log.writer
from acq.errors import LogFileError
from acq.log.reader import (
    iter_message_columns,
    iter_messages,
    iter_raw,
    json_to_arrays,
    log_parts,
    open_log,
    read_json,
    topics,
)
from acq.log.schemas import SCHEMAS, schema_name_for_topic
from acq.log.writer import LogWriter, part_path

T0 = 1_760_000_000_000_000_000  # ns since the Unix epoch (2025-10-09)


class FakeClock:
    """A monotonic clock the test advances by hand (s)."""

    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def mcap_messages(path, **kwargs):
    """(topic, log_time, data, sequence) of every message, read by the mcap library (file order)."""
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        return [(c.topic, m.log_time, m.data, m.sequence)
                for _, c, m in reader.iter_messages(log_time_order=False, **kwargs)]


def nonseeking_messages(path):
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in
                NonSeekingReader(f, validate_crcs=True).iter_messages(log_time_order=False)]


def payloads(n: int, seed: int = 1) -> list[bytes]:
    rng = random.Random(seed)
    return [rng.randbytes(rng.randint(1, 320)) for _ in range(n)]


# -- raw channels ---------------------------------------------------------------------------------


def test_raw_bytes_round_trip_exactly(tmp_path):
    path = tmp_path / "dive.mcap"
    reads = payloads(500) + [bytes(range(256)), b"\x00", b"\xff" * 4096]
    clock = FakeClock()
    with LogWriter(path, clock=clock) as log:
        for i, data in enumerate(reads):
            clock.t = i * 0.013
            log.write_raw("gx3", data, T0 + i * 13_000_000)
    expected = [("/gx3/raw", T0 + i * 13_000_000, data, i) for i, data in enumerate(reads)]
    assert mcap_messages(path) == expected
    assert nonseeking_messages(path) == [e[:3] for e in expected]
    assert list(iter_raw(path, "gx3")) == [(t, d) for _, t, d, _ in expected]


def test_chunks_are_zstd_at_polecal_s_level_and_read_back(tmp_path):
    path = tmp_path / "dive.mcap"
    reads = [json.dumps({"t": i * 0.01, "v": [i * 1e-3, -i * 2e-3, 0.5]}).encode() for i in range(20_000)]
    with LogWriter(path) as log:
        for i, data in enumerate(reads):
            log.write_raw("gx3", data, T0 + i * 10_000_000)
    with open(path, "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(chunks) > 1 and all(c.compression == "zstd" for c in chunks)
    for chunk in chunks:
        data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        assert chunk.data == zstandard.ZstdCompressor(level=acq.log.writer.ZSTD_LEVEL).compress(data)
        assert chunk.data != zstandard.compress(data)  # not the library's default level
    assert [d for _, d in iter_raw(path, "gx3")] == reads == [d for _, _, d in nonseeking_messages(path)]


def test_raw_channel_is_schemaless_octet_stream_with_profile(tmp_path):
    path = tmp_path / "dive.mcap"
    with LogWriter(path) as log:
        log.write_raw("phins", b"$HEHDT,5.021,T*29\r\n", T0)
    with open(path, "rb") as f:
        reader = make_reader(f)
        header, summary = reader.get_header(), reader.get_summary()
    assert header.profile == "polecal"
    (channel,) = summary.channels.values()
    assert (channel.topic, channel.schema_id, channel.message_encoding) == (
        "/phins/raw", 0, "application/octet-stream")
    assert channel.metadata["device"] == "phins"
    assert all(c.compression == "zstd" for c in summary.chunk_indexes)
    # message indexes (what @mcap/core needs to read a chunk): one per channel of each chunk
    assert all(set(c.message_index_offsets) == {channel.id} for c in summary.chunk_indexes)


def test_empty_reads_are_not_logged(tmp_path):
    path = tmp_path / "dive.mcap"
    with LogWriter(path) as log:
        log.write_raw("gx3", b"", T0)
        log.write_raw("gx3", b"\x01", T0 + 1)
        log.write_raw("gx3", bytearray(), T0 + 2)
    assert list(iter_raw(path, "gx3")) == [(T0 + 1, b"\x01")]


def test_raw_comes_back_in_arrival_order_when_the_host_clock_steps_back(tmp_path):
    path = tmp_path / "dive.mcap"
    times = [T0 + 3_000_000_000, T0 + 3_010_000_000, T0 + 1_000_000_000, T0 + 1_010_000_000]  # NTP step
    with LogWriter(path) as log:
        for i, t in enumerate(times):
            log.write_raw("gx3", bytes([i]), t)
    assert list(iter_raw(path, "gx3")) == [(t, bytes([i])) for i, t in enumerate(times)]


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["gx3", "phins", "adv"]), st.binary(min_size=0, max_size=200)),
                max_size=60))
def test_any_interleaving_of_reads_round_trips(tmp_path_factory, reads):
    path = tmp_path_factory.mktemp("prop") / "dive.mcap"
    with LogWriter(path, flush_interval_s=1e-9, fsync=False) as log:  # a chunk per read
        for i, (device, data) in enumerate(reads):
            log.write_raw(device, data, T0 + i)
    for device in ("gx3", "phins", "adv"):
        want = [(T0 + i, d) for i, (dev, d) in enumerate(reads) if dev == device and d]
        if want:
            assert list(iter_raw(path, device)) == want
    everything = [(T0 + i, d) for i, (_, d) in enumerate(reads) if d]
    assert [(t, d) for _, t, d, _ in mcap_messages(path)] == everything


# -- decoded JSON channels ------------------------------------------------------------------------


def test_json_channels_carry_their_json_schema(tmp_path):
    path = tmp_path / "dive.mcap"
    imu = {"type": "gx3.accel_rate_mag_orient", "ticks": 21769837, "gyro_radps": [0.00364, -0.00154, 0.00373],
           "accel_mps2": [0.0534, 0.0728, 9.798], "mag_gauss": [0.3204, -0.5433, -0.3191]}
    motion = {k: [0.1, 0.2, 0.3] for k in ("dv_b_mps", "v_mu_ned_mps", "v_adv_ned_mps", "sigma_dv_b_mps",
                                            "gyro_bias_radps", "accel_bias_mps2")}
    with LogWriter(path) as log:
        log.write_json("/gx3/imu", imu, T0)
        log.write_json("/fusion/motion", motion, T0 + 5)
        log.write_json("/gx3/imu", imu, T0 + 10)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == {"polecal.gx3.Imu", "polecal.fusion.Motion"}  # each registered once
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
        assert json.loads(schema.data) == SCHEMAS[schema_name_for_topic(channel.topic)]
    assert read_json(path, "/gx3/imu") == [(T0, imu), (T0 + 10, imu)]
    assert read_json(path, "/fusion/motion") == [(T0 + 5, motion)]


def test_non_numbers_are_missing_keys_and_matrices_flat(tmp_path):
    """JSON has no NaN and a Foxglove schema one type per field: a value that is not a number is
    left out (its key missing), a matrix written row-major."""
    path = tmp_path / "dive.mcap"
    M = np.arange(9.0).reshape(3, 3)
    with LogWriter(path) as log:
        log.write_json("/gx3/imu", {"gyro_radps": np.array([np.nan, 1.0, np.inf]), "t_dev_s": np.float64("nan"),
                                    "accel_mps2": np.array([0.0, 0.0, 9.8]), "orientation_matrix": M,
                                    "ticks": None, "type": "accel_rate_mag_orient"}, T0)
        log.write_json("/gx3/imu", {"orientation_matrix": M, "ticks": 5}, T0 + 1)
        log.write_config({"microstrain": {"lever_arm_tolerance_m": [[-0.01, 0.01], [-0.02, 0.01]],
                                          "pivot_m": None}, "site": {"latitude_deg": float("nan")}}, T0)
    (_, first), (_, second) = read_json(path, "/gx3/imu")
    assert first == {"accel_mps2": [0.0, 0.0, 9.8], "orientation_matrix": list(range(9)),
                     "type": "accel_rate_mag_orient"}
    assert second == {"orientation_matrix": list(range(9)), "ticks": 5}
    ((_, config),) = read_json(path, "/polecal/config")
    assert config == {"microstrain": {"lever_arm_tolerance_m": [-0.01, 0.01, -0.02, 0.01]}, "site": {}}
    for raw in (m.data for m in iter_messages(path)):
        json.loads(raw, parse_constant=lambda name: pytest.fail(f"non-JSON constant {name}"))
        assert b"null" not in raw


def info_schema(path, topic):
    return open_log(path).topics[topic].schema_name


def test_events_and_config(tmp_path):
    path = tmp_path / "dive.mcap"
    config = {"microstrain": {"lever_arm_m": [1.958, 0.408, 0.731]}, "source": "calib/default_config.toml"}
    with LogWriter(path, now_ns=lambda: T0 + 7) as log:
        log.write_config(config)
        log.write_event("gx3", "connect", port="/dev/polecal/gx3")
        log.write_event("phins", "checksum_errors", log_time_ns=T0 + 9, bad_checksums=3, skipped_bytes=17)
        log.write_clock("gx3", {"t0_s": 1.76e9, "skew": 3.2e-6}, T0 + 11)
    assert read_json(path, "/polecal/config") == [(T0 + 7, config)]
    assert read_json(path, "/gx3/events") == [(T0 + 7, {"device": "gx3", "kind": "connect",
                                                        "port": "/dev/polecal/gx3"})]
    assert read_json(path, "/phins/events") == [(T0 + 9, {"device": "phins", "kind": "checksum_errors",
                                                          "bad_checksums": 3, "skipped_bytes": 17})]
    assert read_json(path, "/gx3/clock") == [(T0 + 11, {"device": "gx3", "t0_s": 1.76e9, "skew": 3.2e-6})]
    # the same events as foxglove.Log, for Foxglove's Log panel: level, text, device, where the event is
    assert read_json(path, "/gx3/log") == [(T0 + 7, {
        "timestamp": {"sec": T0 // 10**9, "nsec": 7}, "level": 2, "message": "connect: port=/dev/polecal/gx3",
        "name": "gx3", "file": "/gx3/events", "line": 0})]
    ((_, log),) = read_json(path, "/phins/log")
    assert (log["level"], log["message"]) == (2, "checksum_errors: bad_checksums=3, skipped_bytes=17")
    assert info_schema(path, "/gx3/log") == "foxglove.Log"
    info = open_log(path)
    assert info.topics["/gx3/clock"].schema_name == "polecal.ClockModel"
    assert info.topics["/gx3/events"].schema_name == "polecal.DeviceEvent"
    assert info.topics["/polecal/config"].schema_name == "polecal.Config"


def test_schema_defaults_per_topic():
    assert schema_name_for_topic("/gx3/imu") == "polecal.gx3.Imu"
    assert schema_name_for_topic("/adv/clock") == "polecal.ClockModel"
    assert schema_name_for_topic("/phins/events") == "polecal.DeviceEvent"
    assert schema_name_for_topic("/fusion/current") == "polecal.fusion.Current"
    assert schema_name_for_topic("/gx3/raw") is None
    assert schema_name_for_topic("/gx3/log") == "foxglove.Log"
    assert schema_name_for_topic("/tf") == "foxglove.FrameTransforms"


def test_json_to_arrays_shapes_missing_and_null(tmp_path):
    path = tmp_path / "dive.mcap"
    with LogWriter(path) as log:
        for i in range(5):
            obj = {"ticks": 1000 * i, "gyro_radps": [i, 2 * i, 3 * i], "raw": {"timer": i}}
            if i == 2:
                del obj["gyro_radps"]
            if i == 3:
                obj["gyro_radps"] = [None, 1.0, 2.0]
            log.write_json("/gx3/imu", obj, T0 + i)
    cols = json_to_arrays(path, "/gx3/imu", ["ticks", "gyro_radps", "raw.timer", "absent"])
    np.testing.assert_array_equal(cols["log_time_ns"], T0 + np.arange(5))
    assert cols["log_time_ns"].dtype == np.int64
    np.testing.assert_array_equal(cols["ticks"], [0, 1000, 2000, 3000, 4000])
    # a vector holding a None is left out by the writer, as a missing one: NaN
    np.testing.assert_array_equal(cols["gyro_radps"], [[0, 0, 0], [1, 2, 3], [np.nan] * 3, [np.nan] * 3,
                                                       [4, 8, 12]])
    np.testing.assert_array_equal(cols["raw.timer"], np.arange(5))
    assert np.isnan(cols["absent"]).all() and cols["absent"].shape == (5,)


def test_json_to_arrays_rejects_ragged_vectors(tmp_path):
    path = tmp_path / "dive.mcap"
    with LogWriter(path) as log:
        log.write_json("/gx3/imu", {"gyro_radps": [1.0, 2.0, 3.0]}, T0)
        log.write_json("/gx3/imu", {"gyro_radps": [1.0, 2.0]}, T0 + 1)
    with pytest.raises(LogFileError, match="gyro_radps"):
        json_to_arrays(path, "/gx3/imu", ["gyro_radps"])


# -- flushing, splitting, threads ------------------------------------------------------------------


def test_flushes_at_least_once_per_interval(tmp_path):
    path = tmp_path / "dive.mcap"
    clock = FakeClock()
    with LogWriter(path, clock=clock, flush_interval_s=1.0) as log:
        for i in range(1000):  # 10 s at 100 Hz
            clock.t = i * 0.01
            log.write_raw("gx3", b"\x75\x65" + i.to_bytes(4, "big"), T0 + i * 10_000_000)
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) == 10
    assert all(c.message_end_time - c.message_start_time <= 1_000_000_000 for c in chunks)


def test_maybe_flush_puts_an_idle_stream_on_disk(tmp_path):
    path = tmp_path / "dive.mcap"
    clock = FakeClock()
    log = LogWriter(path, clock=clock)
    log.write_raw("phins", b"$PIXSE,ATITUD,1.0,2.0*00\r\n", T0)
    assert log.stats.messages_flushed == 0
    clock.t = 0.5
    assert not log.maybe_flush()
    clock.t = 1.2
    assert log.maybe_flush()
    assert log.stats.messages_flushed == 1
    with open(path, "rb") as f:  # the open log, as a reader would see it after a crash now
        cut = f.read()
    assert cut.startswith(acq.log.writer.MAGIC) and not cut.endswith(acq.log.writer.MAGIC)
    from acq.log.recover import recover

    (tmp_path / "copy.mcap").write_bytes(cut)
    report = recover(tmp_path / "copy.mcap", tmp_path / "rec.mcap")
    assert report.messages == {"/phins/raw": 1}
    log.close()
    log.close()  # idempotent
    with pytest.raises(LogFileError, match="closed"):
        log.write_raw("phins", b"x", T0)


def _split_run(tmp_path, **split):
    clock = FakeClock()
    reads = payloads(3000, seed=7)
    config = {"microstrain": {"baud": 115200}}
    with LogWriter(tmp_path / "dive.mcap", clock=clock, flush_interval_s=0.5, **split) as log:
        log.write_config(config, T0)
        for i, data in enumerate(reads):
            clock.t = i * 0.01
            log.write_raw("gx3", data, T0 + i * 10_000_000)
        paths = log.paths
    return paths, reads, config


def test_split_by_size(tmp_path):
    paths, reads, config = _split_run(tmp_path, split_bytes=60_000)
    assert len(paths) > 3
    assert paths == log_parts(tmp_path / "dive.mcap")
    assert paths[1] == tmp_path / "dive-0001.mcap" == part_path(tmp_path / "dive.mcap", 1)
    got = []
    for path in paths:
        assert [obj for _, obj in read_json(path, "/polecal/config")] == [config]  # repeated in each part
        messages = mcap_messages(path)
        assert messages[0][0] == "/polecal/config"
        got += [m for m in messages if m[0] == "/gx3/raw"]
    for path in paths[:-1]:  # rolls at the first flush past the size: at most one interval over
        assert 60_000 <= os.path.getsize(path) < 60_000 + 50 * 320 + 2_000
    assert [d for _, _, d, _ in got] == reads
    assert [s for *_, s in got] == list(range(len(reads)))  # sequence continues across parts


def test_split_by_duration(tmp_path):
    paths, reads, _ = _split_run(tmp_path, split_seconds=10.0)
    assert len(paths) == 3  # 30 s of data
    spans = []
    for path in paths:
        times = [t for topic, t, _, _ in mcap_messages(path) if topic == "/gx3/raw"]
        spans.append((times[-1] - times[0]) / 1e9)
    assert spans[0] == pytest.approx(10.0, abs=0.51) and spans[1] == pytest.approx(10.0, abs=0.51)
    assert sum(len(list(iter_raw(p, "gx3"))) for p in paths) == len(reads)


def test_threads_write_concurrently(tmp_path):
    path = tmp_path / "dive.mcap"
    n = 2000
    with LogWriter(path, flush_interval_s=0.01, fsync=False) as log:
        def work(device):
            for i in range(n):
                log.write_raw(device, f"{device}:{i}".encode(), T0 + i)
                if i % 100 == 0:
                    log.write_event(device, "configuration", step=i)
        threads = [threading.Thread(target=work, args=(d,)) for d in ("gx3", "phins", "adv", "dvl")]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    devices = ("gx3", "phins", "adv", "dvl")
    assert topics(path) == {f"/{d}/{k}": (n if k == "raw" else n // 100) for d in devices
                            for k in ("raw", "events", "log")}
    for device in ("gx3", "phins", "adv", "dvl"):
        assert [d for _, d in iter_raw(path, device)] == [f"{device}:{i}".encode() for i in range(n)]


# -- bad input and write errors --------------------------------------------------------------------


def test_refuses_to_overwrite_a_log(tmp_path):
    path = tmp_path / "dive.mcap"
    LogWriter(path).close()
    with pytest.raises(LogFileError, match="already exists"):
        LogWriter(path)
    LogWriter(path, overwrite=True).close()
    with pytest.raises(LogFileError, match="cannot create"):
        LogWriter(tmp_path / "no" / "such" / "dir.mcap")


def test_bad_arguments(tmp_path):
    with LogWriter(tmp_path / "dive.mcap") as log:
        with pytest.raises(ValueError, match="device"):
            log.write_raw("GX3 ", b"x", T0)
        with pytest.raises(ValueError, match="device"):
            log.write_raw("../etc", b"x", T0)
        with pytest.raises(TypeError):
            log.write_raw("gx3", b"x", 1.7e18)  # a float cannot hold ns
        with pytest.raises(ValueError, match="outside"):
            log.write_raw("gx3", b"x", -1)
        with pytest.raises(ValueError, match="no default schema"):
            log.write_json("/gx3/whatever", {}, T0)
        with pytest.raises(ValueError, match="unknown schema"):
            log.write_json("/gx3/imu", {}, T0, schema_name="nope")
        with pytest.raises(ValueError, match="bad topic"):
            log.write_json("gx3 imu", {}, T0, schema_name="polecal.gx3.Imu")
        with pytest.raises(TypeError):
            log.write_json("/gx3/imu", [1, 2], T0)
    with pytest.raises(ValueError):
        LogWriter(tmp_path / "b.mcap", split_bytes=0)


def test_reader_errors(tmp_path):
    with pytest.raises(LogFileError, match="does not exist"):
        open_log(tmp_path / "none.mcap")
    with pytest.raises(LogFileError, match="directory"):
        open_log(tmp_path)
    (tmp_path / "notes.txt").write_text("not a log\n" * 10)
    with pytest.raises(LogFileError, match="not an MCAP file"):
        list(iter_raw(tmp_path / "notes.txt", "gx3"))
    path = tmp_path / "dive.mcap"
    with LogWriter(path) as log:
        log.write_raw("gx3", b"abc", T0)
        log.write_json("/gx3/imu", {"ticks": 1}, T0)
    with pytest.raises(LogFileError, match=r"no topic /phins/raw \(it has: /gx3/imu, /gx3/raw\)"):
        list(iter_raw(path, "phins"))
    with pytest.raises(LogFileError, match="not JSON"):
        read_json(path, "/gx3/raw")
    data = path.read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[:-20])
    with pytest.raises(LogFileError, match="truncated.*polecal recover"):
        open_log(tmp_path / "cut.mcap")
    with pytest.raises(LogFileError, match="truncated.*polecal recover"):
        list(iter_raw(tmp_path / "cut.mcap", "gx3"))


def test_reads_what_the_mcap_writer_writes_with_other_options(tmp_path):
    reads = payloads(300, seed=3)
    options = [dict(compression=CompressionType.LZ4), dict(compression=CompressionType.NONE),
               dict(index_types=IndexType.ALL, chunk_size=2000), dict(use_chunking=False)]
    for k, option in enumerate(options):
        path = tmp_path / f"other{k}.mcap"
        with open(path, "wb") as f:
            writer = Writer(f, **option)
            writer.start(profile="x", library="y")
            schema = writer.register_schema("s", "jsonschema", b'{"type":"object"}')
            raw = writer.register_channel("/gx3/raw", "application/octet-stream", 0)
            imu = writer.register_channel("/gx3/imu", "json", schema)
            for i, data in enumerate(reads):
                writer.add_message(raw, T0 + i, data, T0 + i, i)
                writer.add_message(imu, T0 + i, json.dumps({"i": i}).encode(), T0 + i, i)
            writer.finish()
        assert list(iter_raw(path, "gx3")) == [(T0 + i, d) for i, d in enumerate(reads)], option
        with open(path, "rb") as f:  # the mcap library's own reader, in file order
            stored = [(c.topic, m.log_time, m.data) for _, c, m in NonSeekingReader(f).iter_messages()]
        for wanted in (None, ["/gx3/raw"]):
            columns = [(batch.topics[i], t, data) for batch in iter_message_columns(path, wanted)
                       for i, t, data in zip(batch.channel_ids, batch.log_times, batch.datas, strict=True)]
            assert columns == [m for m in stored if wanted is None or m[0] in wanted], option
        np.testing.assert_array_equal(json_to_arrays(path, "/gx3/imu", ["i"])["i"], np.arange(300))
        info = open_log(path)
        assert info.profile == "x" and info.message_count == 600
        assert info.topics["/gx3/raw"].message_count == 300


class _SmallDisk(io.FileIO):
    """A file on a disk with room for ``limit`` bytes: writes past it fail with ENOSPC."""

    limit = 0
    stay_full = False  # once full, also refuse the bytes freed by truncation

    def write(self, b):
        room = self.limit - self.tell()
        if room <= 0 or (self.stay_full and getattr(self, "_full", False)):
            self._full = True
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return super().write(bytes(b)[:room])


@pytest.mark.parametrize("stay_full", [False, True])
def test_disk_full_keeps_everything_up_to_the_last_flush(tmp_path, monkeypatch, stay_full):
    disk = type("Disk", (_SmallDisk,), {"limit": 40_000, "stay_full": stay_full})
    monkeypatch.setattr(acq.log.writer, "_open_output", lambda path, overwrite: disk(path, "wb"))
    path = tmp_path / "dive.mcap"
    clock = FakeClock()
    reads = payloads(5000, seed=11)
    log = LogWriter(path, clock=clock, flush_interval_s=0.1)
    flushed = 0
    with pytest.raises(LogFileError) as caught:
        for i, data in enumerate(reads):
            clock.t = i * 0.01
            flushed = log.stats.messages_flushed
            log.write_raw("gx3", data, T0 + i)
    message = str(caught.value)
    assert str(path) in message and os.strerror(errno.ENOSPC) in message
    assert flushed > 100
    log.close()  # no second error
    assert log.error is caught.value
    with pytest.raises(LogFileError, match="earlier error"):
        log.write_raw("gx3", b"x", T0)
    if stay_full:  # no room for an ending: the file stops at the last flush, for `polecal recover`
        with pytest.raises(LogFileError, match="truncated"):
            open_log(path)
        from acq.log.recover import recover

        recover(path, tmp_path / "rec.mcap")
        path = tmp_path / "rec.mcap"
    got = [d for _, _, d, _ in mcap_messages(path)]  # the mcap library reads the file as it is
    assert got == reads[:flushed]
    assert [d for _, d in iter_raw(path, "gx3")] == reads[:flushed]


def test_the_folder_is_fsynced_when_a_log_or_a_part_is_created(tmp_path, monkeypatch):
    """A new file's name survives a power loss only once its directory is fsync'ed (POSIX)."""
    synced = []
    real_fsync = os.fsync

    def fsync(fd):
        synced.append(os.path.realpath(f"/proc/self/fd/{fd}"))
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    clock = FakeClock()
    with LogWriter(tmp_path / "dive.mcap", split_seconds=1.0, clock=clock) as log:
        for i in range(30):
            clock.t = i * 0.1
            log.write_raw("gx3", b"x" * 10, T0 + i)
        parts = log.paths
    assert len(parts) == 3
    assert synced.count(os.path.realpath(tmp_path)) == len(parts)  # once per part created
    with LogWriter(tmp_path / "quick.mcap", fsync=False) as log:
        log.write_raw("gx3", b"x", T0)
    assert synced.count(os.path.realpath(tmp_path)) == len(parts)  # fsync=False: none
