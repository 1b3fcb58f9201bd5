"""PHINS Std Bin: streaming framer + decode, and batch decode, against a naive per-byte framer.

Streams (all frames valid, back to back, fed in 64 KiB chunks):

* ``typical``: the emulator's default layout (v3, 8 blocks: attitude, body rates, position,
  NED velocity, date, user status, quaternion, specific force; 122 B), random values;
* ``V3 log``: the 17 real frames of tests/data/stdbin/log_STDBIN_V3.log repeated (729 B, 41
  blocks incl. external sensors, 178 raw values) — the heaviest layout in the test data.

Rates are frames per CPU second of this process (``time.process_time``): "on one core" even
when the machine is shared; each line is the best of 3 tries, polecal's and the baseline's
interleaved (the baseline on a twentieth of the stream). Baseline, in the same process: a naive framer that
takes one byte at a time into a buffer (state machine on ``IX``, version, header, length),
checks the sum, then decodes by walking the table field by field (one ``struct.unpack_from``
and one conversion per field) into the same fields and raw dicts.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from acq.message import Message
from acq.phins.stdbin_batch import decode_capture
from acq.phins.stdbin_codec import encode_raw, utc_seconds
from acq.phins.stdbin_emulator import DEFAULT_BLOCKS
from acq.phins.stdbin_framer import StdbinFramer
from acq.phins.stdbin_table import HEADERS, TICKS_PER_S, layout, layout_for_blocks
from bench.common import Result, best_cpu_times

TRIES = 3

CHUNK = 65536
V3_LOG = Path(__file__).resolve().parent.parent / "tests" / "data" / "stdbin" / "log_STDBIN_V3.log"
TYPICAL = DEFAULT_BLOCKS  # the emulator's default layout


def _typical_frames(n: int, seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    lay = layout_for_blocks(3, TYPICAL)
    frames = []
    for i in range(n):
        raw = {"header.protocol_version": 3, "header.navigation_bitmask": lay.nav_mask,
               "header.extended_navigation_bitmask": 0, "header.external_data_bitmask": 0,
               "header.validity_time_100us": 1000 * i, "header.counter": i}
        for name, f, _ in lay.raw_fields:
            if not name.startswith("header."):
                raw[name] = float(rng.normal()) if f.kind == "float" else int(rng.integers(0, 1 << 31))
        raw.update({"position.altitude_ref": 0, "system_date.day": 12, "system_date.month": 12,
                    "system_date.year": 2026, "ins_user_status.status": 0x30000000})
        frames.append(encode_raw(raw))
    return b"".join(frames)


def _naive_fields(lay, raw: dict) -> dict:
    out = {}
    for s, sources in lay.si:
        v = [raw[q] for q in sources]
        if s.kind == "linear":
            terms = [x if f is None else x * f for x, f in zip(v, s.factors, strict=True)]
            out[s.name] = terms[0] if len(terms) == 1 else tuple(terms)
        elif s.kind == "ticks":
            out[s.name] = v[0] / TICKS_PER_S
        elif s.kind == "lon":
            out[s.name] = v[0] - 360.0 if v[0] > 180.0 else v[0]
        elif s.kind == "depth":
            out[s.name] = -v[1] if v[0] == 0 else float("nan")
        elif s.kind == "utc":
            out[s.name] = utc_seconds(*v)
    return out


def naive_frames(stream: bytes) -> list[Message]:
    """Baseline: byte-at-a-time framing, field-by-field decoding."""
    out, buf = [], bytearray()
    header = size = None
    for byte in stream:
        buf.append(byte)
        k = len(buf)
        if k == 1 and byte != 0x49 or k == 2 and byte != 0x58 or k == 3 and byte not in HEADERS:
            buf.clear()
            continue
        if k == 3:
            header = HEADERS[byte]
        if header is not None and k == header.size:
            names = [f.name for f in header.fields]
            values = dict(zip(names, struct.unpack_from(header.format, buf), strict=True))
            lay = layout(values["protocol_version"], values["navigation_bitmask"],
                         values.get("extended_navigation_bitmask", 0), values["external_data_bitmask"])
            size = values["telegram_size"]
            if lay is None or lay.size != size:
                buf.clear()
                header = size = None
        if size is not None and k == size:
            if sum(buf[:-4]) & 0xFFFFFFFF == int.from_bytes(buf[-4:], "big"):
                raw = {name: struct.unpack_from(f.struct, buf, off)[0] for name, f, off in lay.raw_fields}
                out.append(Message("stdbin", "nav", _naive_fields(lay, raw), raw))
            buf.clear()
            header = size = None
    return out



def _streaming(stream: bytes) -> int:
    framer = StdbinFramer()
    return sum(len(framer.feed(stream[i:i + CHUNK])) for i in range(0, len(stream), CHUNK))


def run(quick: bool = False) -> list[Result]:
    n = 20_000 if quick else 100_000
    typical = _typical_frames(n)
    v3 = V3_LOG.read_bytes() * (max(1, n // 17 // 5))
    results = []
    cases = (("typical 122 B", typical, "≥ 100 000 frames/s"), ("V3 log 729 B", v3, ""))
    for name, stream, target in cases:
        frames = _streaming(stream)
        base_stream = stream[: len(stream) // 20]
        base_frames = len(naive_frames(base_stream))
        assert abs(base_frames - frames / 20) <= 1
        t = best_cpu_times({"naive": lambda s=base_stream: naive_frames(s), "stream": lambda s=stream: _streaming(s),
                            "batch": lambda s=stream: decode_capture(s)}, TRIES)
        t_stream, t_batch = t["stream"], t["batch"]
        rate_naive = base_frames / t["naive"]
        results.append(Result(f"stdbin framer+decode, {name}", frames / t_stream, "frames/s", rate_naive,
                              target=target, note=f"{t_stream / frames * 1e6:.1f} µs/frame, 64 KiB chunks",
                              tries=TRIES))
        results.append(Result(f"stdbin decode_capture, {name}", frames / t_batch, "frames/s", rate_naive,
                              note=f"{len(stream) / t_batch / 1e6:.0f} MB/s", tries=TRIES))
    return results
