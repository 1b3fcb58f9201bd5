"""MIP decoding speed: streaming framer and batch decoder vs a naive per-byte parser.

Input: the real static capture (tests/data/mip: 48-byte 0x80 packets with Euler, accel and
gyro fields, two ACKs) repeated, and a synthetic stream of 62-byte packets (accel, gyro,
timestamp at 1000 Hz: the emulator's output). The streaming framer is fed chunks of 4 KiB,
64 KiB and 1 MiB and returns a Frame with a Message per packet; the batch decoder returns SI
tables for the whole capture. The baseline is the straightforward parser: a byte-at-a-time
state machine that waits for 75 65, reads the length, collects the packet, checks the
Fletcher sums and decodes it with :func:`acq.mip.codec.decode` (the same Frames and
Messages). The emulator line times :class:`acq.mip.emulator.MipEmulator` producing the
synthetic stream. Target (issue 3): streaming ≥ 200 000 packets/s, one core. Every line is the best of 3
wall-clock tries, polecal's and the baseline's interleaved.
"""

from __future__ import annotations

from pathlib import Path

from acq.message import Frame
from acq.mip.batch import decode_capture
from acq.mip.codec import decode
from acq.mip.emulator import MipEmulator
from acq.mip.framer import MipFramer
from bench.common import Result, best_times

CAPTURE = Path(__file__).resolve().parent.parent / "tests" / "data" / "mip" / "mip_static.bin"
CHUNKS = (4096, 65536, 1 << 20)
TRIES = 3


def naive_parse(data: bytes) -> list[Frame]:
    """The baseline: one byte at a time, then the codec's decode of each complete packet."""
    frames: list[Frame] = []
    buf = bytearray()
    want = 0
    for i, b in enumerate(data):
        if not buf:
            if b == 0x75:
                buf.append(b)
            continue
        if len(buf) == 1 and b != 0x65:
            buf.clear()
            if b == 0x75:
                buf.append(b)
            continue
        buf.append(b)
        if len(buf) == 4:
            want = b + 6
        if len(buf) < 4 or len(buf) < want:
            continue
        a = c = 0
        for x in buf[:-2]:
            a = (a + x) & 0xFF
            c = (c + a) & 0xFF
        if buf[-2] == a and buf[-1] == c:
            packet = bytes(buf)
            frames.append(Frame(packet, decode(packet), i + 1 - len(packet)))
        buf.clear()
    return frames


def _stream(data: bytes, chunk: int) -> int:
    framer = MipFramer()
    count = 0
    for i in range(0, len(data), chunk):
        count += len(framer.feed(data[i:i + chunk]))
    return count


def run(quick: bool = False) -> list[Result]:
    real = CAPTURE.read_bytes()[:13748]          # 288 whole packets
    copies = 40 if quick else 400
    data = real * copies
    n = 288 * copies
    base_data = real * (4 if quick else 20)
    n_base = len(naive_parse(base_data))
    if n_base != 288 * (4 if quick else 20):
        raise AssertionError("baseline did not decode the capture")
    for chunk in CHUNKS:
        if _stream(data, chunk) != n:
            raise AssertionError("framer did not decode the capture")
    if len(decode_capture(data).frames) != n:
        raise AssertionError("batch decoder did not decode the capture")
    seconds = 10 if quick else 100
    synthetic = MipEmulator(imu_format=((0x04, 1), (0x05, 1), (0x0E, 1))).poll(seconds - 0.0005)
    m = seconds * 1000
    if _stream(synthetic, 65536) != m:
        raise AssertionError("framer did not decode the emulator stream")
    fns = {"naive": lambda: naive_parse(base_data)}
    fns.update({chunk: lambda chunk=chunk: _stream(data, chunk) for chunk in CHUNKS})
    fns["batch"] = lambda: decode_capture(data)
    fns["synthetic"] = lambda: _stream(synthetic, 65536)
    fns["emulator"] = lambda: MipEmulator(imu_format=((0x04, 1), (0x05, 1), (0x0E, 1))).poll(seconds - 0.0005)
    t = best_times(fns, TRIES)
    baseline = n_base / t["naive"]
    results = [Result(f"mip streaming framer, {chunk // 1024} KiB chunks", n / t[chunk], "packets/s", baseline,
                      "≥ 200,000", f"{n} packets, real capture", TRIES) for chunk in CHUNKS]
    results.append(Result("mip batch decode_capture", n / t["batch"], "packets/s", baseline, "", f"{n} packets",
                          TRIES))
    results.append(Result("mip streaming framer, 64 KiB, accel+gyro+ticks", m / t["synthetic"], "packets/s",
                          baseline, "≥ 200,000", f"{m} packets of 62 B", TRIES))
    results.append(Result("mip emulator streaming", m / t["emulator"], "packets/s", note=f"{m} packets of 62 B",
                          tries=TRIES))
    return results


if __name__ == "__main__":
    from bench.common import report

    report(run())
