"""GX3 single-byte decoding speed: streaming framer and batch decoder vs a naive per-byte parser.

Input: a clean stream of 0xCC frames (79 bytes: accel, rate, mag, orientation matrix, timer)
of a tumbling sensor. The streaming framer is fed 64 KiB chunks and returns a Frame with a
Message per frame (the frames of each chunk are dropped after counting, as a logger would);
the batch decoder returns SI columns for the whole capture. The baseline is the
straightforward parser: a byte-at-a-time state machine that waits for 0xCC, collects 79
bytes, checks the sum and unpacks with ``struct``, building the same Frame and Message.
Targets (issue 3): streaming ≥ 300 000 frames/s, batch ≥ 5 000 000 frames/s, one core.
Every line is the best of 3 wall-clock tries, polecal's and the baseline's interleaved.
"""

from __future__ import annotations

import struct

import numpy as np
from scipy.spatial.transform import Rotation

from acq.gx3.batch import decode_capture, encode_frames
from acq.gx3.framer import Gx3Framer
from acq.message import Frame, Message
from bench.common import Result, best_times

TRIES = 3

G = 9.80665
CHUNK = 64 * 1024
_CC = struct.Struct(">18fI")


def make_stream(n: int, seed: int = 0) -> bytes:
    """``n`` 0xCC frames at 100 Hz of a slowly tumbling sensor."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 100.0
    rotvec = np.column_stack([0.3 * np.sin(0.5 * t), 0.2 * np.cos(0.3 * t), 0.1 * t])
    m = Rotation.from_rotvec(rotvec).as_matrix()
    return encode_frames("accel_rate_mag_orient", accel_mps2=m @ [0.0, 0.0, -G] + rng.normal(0, 0.05, (n, 3)),
                         gyro_radps=rng.normal(0, 0.01, (n, 3)), mag_gauss=m @ [0.2, 0.0, 0.45],
                         orientation_matrix=m, ticks=np.arange(n) * 625)


def naive_parse(data: bytes) -> list[Frame]:
    """The baseline: one byte at a time, struct.unpack, a Message per frame."""
    frames: list[Frame] = []
    buf = bytearray()
    for i, b in enumerate(data):
        if not buf:
            if b == 0xCC:
                buf.append(b)
            continue
        buf.append(b)
        if len(buf) < 79:
            continue
        if sum(buf[:77]) & 0xFFFF == (buf[77] << 8 | buf[78]):
            v = _CC.unpack_from(buf, 1)
            accel, gyro, mag = np.array(v[0:3]), np.array(v[3:6]), np.array(v[6:9])
            matrix = np.array(v[9:18]).reshape(3, 3)
            msg = Message("gx3", "accel_rate_mag_orient",
                          {"accel_mps2": accel * G, "gyro_radps": gyro, "mag_gauss": mag,
                           "orientation_matrix": matrix, "ticks": v[18], "device_time_s": v[18] / 62_500},
                          {"header": 0xCC, "accel": accel, "gyro": gyro, "mag": mag, "M": matrix,
                           "timer": v[18]})
            frames.append(Frame(bytes(buf), msg, i - 78))
            buf.clear()
        else:
            buf.clear()
    return frames


def _stream(data: bytes) -> int:
    framer = Gx3Framer()
    count = 0
    for i in range(0, len(data), CHUNK):
        count += len(framer.feed(data[i:i + CHUNK]))
    return count


def run(quick: bool = False) -> list[Result]:
    n = 20_000 if quick else 200_000
    n_base = 5_000 if quick else 20_000
    data = make_stream(n)
    base_data = data[:79 * n_base]
    if _stream(data) != n or len(decode_capture(data).tables["accel_rate_mag_orient"]) != n:
        raise AssertionError("bench stream did not decode completely")
    if len(naive_parse(base_data)) != n_base:
        raise AssertionError("baseline did not decode the stream")
    t = best_times({"naive": lambda: naive_parse(base_data), "stream": lambda: _stream(data),
                    "batch": lambda: decode_capture(data)}, TRIES)
    baseline = n_base / t["naive"]
    note = f"{n} frames 0xCC; baseline on the first {n_base}"
    return [
        Result("gx3 streaming framer, 64 KiB chunks", n / t["stream"], "frames/s", baseline, "≥ 300,000", note,
               TRIES),
        Result("gx3 batch decode_capture", n / t["batch"], "frames/s", baseline, "≥ 5,000,000", note, TRIES),
    ]


if __name__ == "__main__":
    from bench.common import report

    report(run())
