"""Nortek Vector: streaming framer + decode, and batch decode, against a naive per-byte framer.

Streams (from :class:`acq.nortek.emulator.VectorEmulator`, 64 Hz, random velocities; every
record valid, back to back, fed in 64 KiB chunks):

* ``velocity``: configuration records, then velocity data (24 B) with system data once a
  second — a plain Vector;
* ``velocity + IMU``: the same with an IMU record (86 B, GX3 0xCC reply) after each velocity
  record — a Vector with the IMU option.

Rates are records per CPU second of this process (``time.process_time``); each line is the
best of 3 tries, polecal's and the baselines' interleaved. Baselines, in the same process:

* naive — a framer that takes one byte at a time into a buffer (state machine on sync, id and
  size), sums the 16-bit words in a Python loop, and decodes each record with
  :func:`acq.nortek.codec.decode_unchecked` (the per-record decoder), on a tenth of the stream;
  "framing only" compares the framer's :func:`~acq.nortek.framer.scan` with the same naive
  framer without decoding;
* dolfyn — what a user would pick for a ``.VEC`` file: ``mhkit.dolfyn.read(path, nens=N)``
  (the dolfyn of MHKiT; without ``nens`` its estimate of the record count from the file size
  fails on these files), against polecal reading the same file and running
  :func:`acq.nortek.batch.decode_capture`; velocity stream only, its velocities checked equal.
"""

from __future__ import annotations

import contextlib
import io
import tempfile
import warnings
from pathlib import Path

import numpy as np

from acq.message import FramerStats
from acq.nortek.batch import decode_capture
from acq.nortek.codec import VelocityContext, decode_unchecked
from acq.nortek.emulator import VectorEmulator
from acq.nortek.framer import NortekFramer, scan
from acq.nortek.table import RECORDS
from acq.samples import AdvSamples
from bench.common import Result, best_cpu_times

CHUNK = 65536
RATE_HZ = 64.0
TRIES = 3


def _stream(n: int, with_imu: bool, seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    samples = AdvSamples(np.arange(n) / RATE_HZ, rng.uniform(-2.0, 2.0, (n, 3)), rng.uniform(0, 100, (n, 3)),
                         rng.uniform(0, 100, n))
    return VectorEmulator(samples, rate_hz=RATE_HZ, with_imu=with_imu).poll(n / RATE_HZ + 1.0)


def naive_records(stream: bytes, decode: bool = True) -> list:
    """Baseline: byte-at-a-time framing, Python word sum, the codec's decode (or the raw bytes)."""
    out, buf, length = [], bytearray(), 0
    ctx = VelocityContext()
    for byte in stream:
        buf.append(byte)
        k = len(buf)
        if k == 1 and byte != 0xA5 or k == 2 and byte not in RECORDS:
            buf.clear()
            continue
        if k == 2 and byte == 0x10:
            length = 24
        elif k == 4 and buf[1] != 0x10:
            length = 2 * (buf[2] | buf[3] << 8)
            spec = RECORDS[buf[1]]
            if spec.length not in (None, length) or length < 4:
                buf.clear()
                continue
        if length and k == length:
            total = 0xB58C
            for i in range(0, length - 2, 2):
                total += buf[i] | buf[i + 1] << 8
            if total & 0xFFFF == buf[-2] | buf[-1] << 8:
                if not decode:
                    out.append(bytes(buf))
                else:
                    msg = decode_unchecked(bytes(buf), ctx)
                    if msg.type == "user_config":
                        ctx = VelocityContext.from_user_config(msg)
                    out.append(msg)
            buf.clear()
            length = 0
    return out



def _framing(stream: bytes) -> int:
    """The framer's scan alone over 64 KiB chunks (records found, not decoded)."""
    stats, buf, count = FramerStats(), bytearray(), 0
    for i in range(0, len(stream), CHUNK):
        buf += stream[i:i + CHUNK]
        found, pos = scan(buf, 0, stats, final=False)
        count += len([bytes(buf[s:s + n]) for s, n in found])
        del buf[:pos]
    return count


def _dolfyn_read(path: Path, n: int) -> np.ndarray:
    """The dolfyn baseline: velocities (3, N) m/s of the ``.VEC`` file at ``path``."""
    from mhkit import dolfyn

    with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        return dolfyn.read(str(path), nens=n)["vel"].values


def _polecal_read(path: Path) -> np.ndarray:
    return decode_capture(path.read_bytes()).velocity["vel_mps"]


def _streaming(stream: bytes) -> int:
    framer = NortekFramer()
    return sum(len(framer.feed(stream[i:i + CHUNK])) for i in range(0, len(stream), CHUNK))


def run(quick: bool = False) -> list[Result]:
    n = 10_000 if quick else 50_000
    results = []
    for name, with_imu in (("velocity", False), ("velocity + IMU", True)):
        stream = _stream(n, with_imu)
        records = _streaming(stream)
        base_stream = stream[: len(stream) // 10]
        base_records = len(naive_records(base_stream))
        assert base_records == _streaming(base_stream)  # the same records, whole stream and tenth
        assert _framing(stream) == records and len(naive_records(base_stream, decode=False)) == base_records
        fns = {"naive": lambda s=base_stream: naive_records(s), "stream": lambda s=stream: _streaming(s),
               "batch": lambda s=stream: decode_capture(s), "scan": lambda s=stream: _framing(s),
               "naive_scan": lambda s=base_stream: naive_records(s, decode=False)}
        with tempfile.TemporaryDirectory() as tmp:
            vec = Path(tmp) / "bench.vec"
            vec.write_bytes(stream)
            if not with_imu:
                velocities = len(decode_capture(stream).velocity)
                if not np.allclose(_dolfyn_read(vec, velocities).T, _polecal_read(vec), atol=1e-6):
                    raise AssertionError("dolfyn and polecal read different velocities")
                fns.update(dolfyn=lambda p=vec, m=velocities: _dolfyn_read(p, m), file=lambda p=vec: _polecal_read(p))
            t = best_cpu_times(fns, TRIES)
        rate_naive = base_records / t["naive"]
        results.append(Result(f"nortek framer+decode, {name}", records / t["stream"], "records/s", rate_naive,
                              note=f"{t['stream'] / records * 1e6:.1f} µs/record, 64 KiB chunks", tries=TRIES))
        results.append(Result(f"nortek decode_capture, {name}", records / t["batch"], "records/s", rate_naive,
                              note=f"{len(stream) / t['batch'] / 1e6:.0f} MB/s", tries=TRIES))
        results.append(Result(f"nortek framing only (scan), {name}", records / t["scan"], "records/s",
                              base_records / t["naive_scan"], note="baseline: naive framing only", tries=TRIES))
        if "dolfyn" in t:
            results.append(Result(f"nortek .VEC file → velocities, {name}", velocities / t["file"], "samples/s",
                                  velocities / t["dolfyn"], note="baseline: mhkit.dolfyn.read", tries=TRIES))
    return results
