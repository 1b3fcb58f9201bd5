"""MCAP log layer: write throughput, bytes per hour, read and recover speed.

Workload (a realistic dive stream): a GX3 streaming 0xCC frames (79 bytes: accel, rate,
mag, orientation matrix, timer, checksum — gx3.md table 1.2) at 100 Hz, read in chunks of
1–4 frames, and a PHINS sending a 20 Hz NMEA burst (HEHDT, ATITUD, POSITI, SPEED_, HEAVE_,
checksummed). Sensor values carry realistic noise so compression sees realistic entropy.
Decoded channels add /gx3/imu (100 Hz), /phins/nav (20 Hz) and /<device>/clock (1 Hz) JSON (and
the writer /gx3/tf, /phins/tf at 10 Hz). The cost of message indexes is measured against the same
log written without them.

Logs are written with a simulated clock, so a chunk holds one simulated second (as in a
real dive) however fast the benchmark runs; ``fsync`` is off for throughput and timed on
its own. Baselines, in the same process, each timed with the same number of tries as polecal
(``TRIES``, interleaved, best kept): for writing, the plain mcap ``Writer`` with its defaults (zstd,
1 MiB chunks, all indexes; one channel per device, ``add_message`` per read, ``json.dumps`` for the
decoded messages) — what a user would write with — and, as the naive floor, the raw reads written
to a plain binary file (``f.write`` per read) and ``json.dumps`` + write of the decoded messages;
the same log without message indexes; the mcap library's own reader for reads.
"""

from __future__ import annotations

import json
import os
import tempfile
from functools import reduce
from pathlib import Path

import numpy as np

from bench.common import Result, best_times

T0_NS = 1_760_000_000_000_000_000
TRIES = 3
"""Tries of every timed measurement, polecal's and its baselines' alike."""
_GX3 = np.dtype([("header", "u1"), ("accel", ">f4", 3), ("rate", ">f4", 3), ("mag", ">f4", 3),
                 ("matrix", ">f4", 9), ("timer", ">u4"), ("checksum", ">u2")])


def gx3_frames(n: int, rng: np.random.Generator) -> np.ndarray:
    """n GX3 0xCC frames at 100 Hz, as bytes (n, 79)."""
    rec = np.zeros(n, _GX3)
    t = np.arange(n) / 100.0
    rec["header"] = 0xCC
    rec["accel"] = [0.00545, 0.00742, 0.99911] + rng.normal(0, 2e-3, (n, 3))
    rec["rate"] = np.c_[0.02 * np.sin(0.3 * t), 0.01 * np.sin(0.5 * t), 0.005 * np.ones(n)] \
        + rng.normal(0, 2e-3, (n, 3))
    rec["mag"] = [0.3204, -0.5433, -0.3191] + rng.normal(0, 2e-3, (n, 3))
    rec["matrix"] = [0.4921, -0.8705, -0.0063, -0.8705, -0.4919, -0.0192, 0.0136, 0.0149, -0.9998] \
        + rng.normal(0, 1e-4, (n, 9))
    rec["timer"] = (21_769_837 + np.arange(n) * 625) & 0xFFFFFFFF
    raw = rec.view(np.uint8).reshape(n, _GX3.itemsize)
    rec["checksum"] = raw[:, :77].sum(axis=1, dtype=np.uint32) & 0xFFFF  # gx3.md 1.1: sum mod 65536
    return rec.view(np.uint8).reshape(n, _GX3.itemsize)


def _nmea(body: str) -> str:
    return f"${body}*{reduce(lambda a, c: a ^ ord(c), body, 0):02X}\r\n"


def phins_burst(k: int, rng: np.random.Generator) -> bytes:
    heading = (123.456 + 0.01 * k + rng.normal(0, 0.002)) % 360
    roll, pitch = rng.normal(1.2, 0.05), rng.normal(-0.6, 0.05)
    lat, lon, alt = 47.9 + 1e-7 * k, 186.22231161 + 1e-7 * k, -731.923 + rng.normal(0, 0.01)
    ve, vn, vu = rng.normal([0.8, 0.3, 0.0], 0.003)
    return "".join([
        _nmea(f"HEHDT,{heading:.3f},T"), _nmea(f"PIXSE,ATITUD,{roll:.3f},{pitch:.3f}"),
        _nmea(f"PIXSE,POSITI,{lat:.8f},{lon:.8f},{alt:.3f}"),
        _nmea(f"PIXSE,SPEED_,{ve:.3f},{vn:.3f},{vu:.3f}"),
        _nmea(f"PIXSE,HEAVE_,{rng.normal(0, 0.01):.3f},{rng.normal(0, 0.01):.3f},{rng.normal(0, 0.01):.3f}"),
    ]).encode()


def dive(seconds: int, seed: int = 0) -> list[tuple[str, bytes, int]]:
    """Raw reads (device, bytes, host time ns) of ``seconds`` of a dive, in arrival order."""
    rng = np.random.default_rng(seed)
    frames = gx3_frames(100 * seconds, rng)
    reads: list[tuple[str, bytes, int]] = []
    i = 0
    while i < len(frames):
        k = int(rng.integers(1, 5))
        t = T0_NS + (i + k - 1) * 10_000_000 + int(rng.integers(0, 3_000_000))
        reads.append(("gx3", frames[i:i + k].tobytes(), t))
        i += k
    for k in range(20 * seconds):
        t = T0_NS + k * 50_000_000 + int(rng.integers(2_000_000, 8_000_000))  # 2–8 ms after the epoch
        reads.append(("phins", phins_burst(k, rng), t))
    reads.sort(key=lambda r: r[2])
    return reads


def decoded(reads: list[tuple[str, bytes, int]]) -> list[tuple[str, dict, int]]:
    """Decoded JSON messages of the dive (what a logger with decoders writes beside the raw)."""
    out: list[tuple[str, dict, int]] = []
    last_clock = {}
    for device, data, t in reads:
        if device == "gx3":
            rec = np.frombuffer(data, _GX3)
            for j, r in enumerate(rec):
                out.append(("/gx3/imu", {"type": "gx3.accel_rate_mag_orient", "ticks": int(r["timer"]),
                                         "accel_mps2": (r["accel"].astype(float) * 9.80665).tolist(),
                                         "gyro_radps": r["rate"].astype(float).tolist(),
                                         "mag_gauss": r["mag"].astype(float).tolist(),
                                         "orientation_matrix": r["matrix"].astype(float).tolist(),
                                         "protocol": "gx3", "t_host_s": t / 1e9},
                            t - (len(rec) - 1 - j) * 10_000_000))
        else:
            out.append(("/phins/nav", {"type": "nmea.nav", "utc_s": t / 1e9, "heading_rad": 2.154,
                                       "roll_rad": 0.021, "pitch_rad": -0.0105,
                                       "vel_ned_mps": [0.3, 0.8, 0.0], "lat_deg": 47.9,
                                       "lon_deg": -173.77768839, "depth_m": 731.923}, t))
        if t - last_clock.get(device, 0) >= 1_000_000_000:
            last_clock[device] = t
            out.append((f"/{device}/clock", {"device": device, "state": "locked", "t0_s": 1.76e9, "skew_ppm": 3.2,
                                             "t0_sigma_s": 2e-5, "skew_sigma_ppm": 0.1, "n_samples": 1000,
                                             "span_s": 60.0, "segment": 0, "jitter_s": 4.1e-4}, t))
    return out


def _items(reads, messages=()) -> list[tuple[float, int, int, str, object]]:
    """Reads (kind 0) and decoded messages (kind 1) merged in time: (clock s, time ns, kind, name, value)."""
    items = [(t, 0, device, data) for device, data, t in reads]
    items += [(t, 1, topic, obj) for topic, obj, t in messages]
    items.sort(key=lambda x: x[0])
    return [((t - T0_NS) / 1e9, t, kind, name, value) for t, kind, name, value in items]


def _write_log(path: Path, items) -> None:
    """Write ``items`` as a logger would, the simulated clock driving the flushes."""
    from acq.log.writer import LogWriter

    clock = [0.0]
    with LogWriter(path, clock=lambda: clock[0], fsync=False, overwrite=True) as log:
        for now, t, kind, name, value in items:
            clock[0] = now
            if kind == 0:
                log.write_raw(name, value, t)
            else:
                log.write_json(name, value, t)


def _write_plain(path: Path, reads) -> None:
    with open(path, "wb") as f:
        for _, data, _ in reads:
            f.write(data)


def _write_mcap_plain(path: Path, items) -> None:
    """``items`` written with the mcap library's ``Writer`` and its defaults, as a user would:
    one channel per topic, the raw bytes as they are, the decoded messages through ``json.dumps``."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        writer = Writer(f)
        writer.start("polecal-bench", "plain")
        channels: dict[str, int] = {}
        for _, t, kind, name, value in items:
            topic = f"/{name}/raw" if kind == 0 else name
            channel = channels.get(topic)
            if channel is None:
                channel = channels[topic] = writer.register_channel(
                    topic, "application/octet-stream" if kind == 0 else "json", 0)
            writer.add_message(channel, t, value if kind == 0 else json.dumps(value).encode(), t)
        writer.finish()


def run(quick: bool = False) -> list[Result]:
    from mcap.reader import NonSeekingReader, make_reader
    from mcap.writer import CompressionType, IndexType, Writer

    import acq.log.writer
    from acq.log.reader import iter_raw, json_to_arrays
    from acq.log.recover import recover

    seconds = 300 if quick else 1800
    reads = dive(seconds)
    messages = decoded(reads)
    raw_bytes = sum(len(d) for _, d, _ in reads)
    results: list[Result] = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        raw_log, full_log, plain = tmp / "raw.mcap", tmp / "full.mcap", tmp / "plain.bin"

        raw_items, all_items = _items(reads), _items(reads, messages)
        raw = best_times({"polecal": lambda: _write_log(raw_log, raw_items),
                          "mcap": lambda: _write_mcap_plain(tmp / "mcap_raw.mcap", raw_items),
                          "plain": lambda: _write_plain(plain, reads)}, TRIES)
        note = f"{len(reads) / seconds:.0f} reads/s needed"
        results.append(Result("raw write (GX3 1–4 frames/read + PHINS bursts)", len(reads) / raw["polecal"], "msg/s",
                              len(reads) / raw["mcap"], note=f"{note}; baseline: plain mcap Writer", tries=TRIES))
        results.append(Result("raw write vs f.write (naive floor)", len(reads) / raw["polecal"], "msg/s",
                              len(reads) / raw["plain"], note=f"{note}; baseline: f.write per read", tries=TRIES))
        results.append(Result("raw write", raw_bytes / raw["polecal"] / 1e6, "MB/s", raw_bytes / raw["mcap"] / 1e6,
                              note="baseline: plain mcap Writer", tries=TRIES))
        results.append(Result("raw write, cost per read", raw["polecal"] / len(reads) * 1e6, "µs",
                              raw["mcap"] / len(reads) * 1e6, note="baseline: plain mcap Writer; CPU per read at "
                              f"60 reads/s: {raw['polecal'] / seconds * 100:.3f} % of one core", tries=TRIES))

        per_hour = 3600 / seconds
        raw_mb_h = raw_bytes * per_hour / 1e6
        results.append(Result("log size, raw channels only", os.path.getsize(raw_log) * per_hour / 1e6,
                              "MB/h", os.path.getsize(tmp / "mcap_raw.mcap") * per_hour / 1e6,
                              note=f"baseline: plain mcap Writer; the raw bytes themselves {raw_mb_h:.1f} MB/h"))

        # message indexes (what @mcap/core, Foxglove's and Lichtblick's reader, needs): their cost in
        # size and write time against the same log without them (polecal's layout before issue 16)
        unindexed = tmp / "unindexed.mcap"
        indexed_writer = acq.log.writer.new_mcap_writer

        def write_unindexed():
            acq.log.writer.new_mcap_writer = lambda stream: Writer(
                stream, chunk_size=acq.log.writer.CHUNK_SIZE, compression=CompressionType.ZSTD,
                index_types=IndexType.CHUNK | IndexType.ATTACHMENT | IndexType.METADATA)
            try:
                _write_log(unindexed, all_items)
            finally:
                acq.log.writer.new_mcap_writer = indexed_writer

        def plain_json():
            with open(tmp / "plain.jsonl", "wb") as f:
                for _, obj, _ in messages:
                    f.write(json.dumps(obj, separators=(",", ":")).encode())

        full = best_times({"polecal": lambda: _write_log(full_log, all_items),
                           "mcap": lambda: _write_mcap_plain(tmp / "mcap_full.mcap", all_items),
                           "unindexed": write_unindexed, "json": plain_json}, TRIES)
        full_mb_h = os.path.getsize(full_log) * per_hour / 1e6
        results.append(Result("log size, raw + decoded JSON + clock", full_mb_h, "MB/h",
                              os.path.getsize(tmp / "mcap_full.mcap") * per_hour / 1e6,
                              note=f"{len(messages) / seconds:.0f} decoded msg/s; baseline: plain mcap Writer "
                                   "(no /gx3/tf, /phins/tf)"))
        results.append(Result("log size with message indexes, raw + decoded", full_mb_h, "MB/h",
                              os.path.getsize(unindexed) * per_hour / 1e6,
                              note="baseline: the same log without message indexes (before issue 16)"))
        n_all = len(reads) + len(messages)
        results.append(Result("write raw + decoded", n_all / full["polecal"], "msg/s", n_all / full["mcap"],
                              note="baseline: plain mcap Writer + json.dumps (polecal also writes /gx3/tf, /phins/tf)",
                              tries=TRIES))
        results.append(Result("write raw + decoded with message indexes", n_all / full["polecal"],
                              "msg/s", n_all / full["unindexed"], note="baseline: without message indexes",
                              tries=TRIES))
        results.append(Result("write raw + decoded vs json.dumps (naive floor)", n_all / full["polecal"], "msg/s",
                              len(messages) / full["json"], note="baseline: json.dumps + write of the decoded only",
                              tries=TRIES))

        def flushes_with_fsync(fsync: bool) -> None:
            from acq.log.writer import LogWriter

            with LogWriter(tmp / "fsync.mcap", fsync=fsync, overwrite=True) as log:
                for k, (device, data, t) in enumerate(reads[:60 * 50]):
                    log.write_raw(device, data, t)
                    if k % 60 == 59:  # one second of reads per flush
                        log.flush()
        flushes = best_times({"on": lambda: flushes_with_fsync(True), "off": lambda: flushes_with_fsync(False)}, TRIES)
        results.append(Result("one second of reads + flush, fsync on", flushes["on"] / 50 * 1e3, "ms",
                              flushes["off"] / 50 * 1e3, note="baseline: same without fsync; incl. open and close",
                              tries=TRIES))

        n_gx3 = sum(1 for r in reads if r[0] == "gx3")

        def mcap_raw():
            with open(raw_log, "rb") as f:
                return sum(1 for _ in make_reader(f).iter_messages(topics=["/gx3/raw"], log_time_order=False))
        read = best_times({"polecal": lambda: sum(1 for _ in iter_raw(raw_log, "gx3")), "mcap": mcap_raw}, TRIES)
        results.append(Result("read iter_raw(gx3)", n_gx3 / read["polecal"], "msg/s", n_gx3 / read["mcap"],
                              note="baseline: mcap make_reader, file order", tries=TRIES))

        n_imu = sum(1 for m in messages if m[0] == "/gx3/imu")
        keys = ["ticks", "accel_mps2", "gyro_radps", "mag_gauss"]

        def mcap_json():
            with open(full_log, "rb") as f:
                rows = [json.loads(m.data) for _, _, m in
                        make_reader(f).iter_messages(topics=["/gx3/imu"], log_time_order=False)]
            return {k: np.array([r[k] for r in rows]) for k in keys}
        arrays = best_times({"polecal": lambda: json_to_arrays(full_log, "/gx3/imu", keys), "mcap": mcap_json},
                            TRIES)
        results.append(Result("json_to_arrays(/gx3/imu, 4 keys)", n_imu / arrays["polecal"], "msg/s",
                              n_imu / arrays["mcap"], note="baseline: mcap reader + json.loads + np.array",
                              tries=TRIES))

        data = full_log.read_bytes()
        (tmp / "cut.mcap").write_bytes(data[:len(data) - 1000])

        def mcap_pass():
            with open(tmp / "cut.mcap", "rb") as f:
                try:
                    for _ in NonSeekingReader(f).iter_messages(log_time_order=False):
                        pass
                except Exception:  # noqa: BLE001 - the cut file ends in an error by design
                    pass
        rec = best_times({"polecal": lambda: recover(tmp / "cut.mcap", tmp / "rec.mcap", overwrite=True),
                          "mcap": mcap_pass}, TRIES)
        results.append(Result("recover (cut log)", len(data) / rec["polecal"] / 1e6, "MB/s",
                              len(data) / rec["mcap"] / 1e6,
                              note=f"{n_all / rec['polecal']:,.0f} msg/s; baseline: mcap NonSeekingReader pass "
                                   "(read only)", tries=TRIES))
    return results
