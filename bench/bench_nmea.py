"""PHINS NMEA decoding speed: streaming framer (+ decode) and batch decoder vs pynmea2 and a naive parser.

Input: the "PHINS standard" burst (13 sentences, ~470 bytes) of a moving vehicle at 20 Hz, made by
:class:`acq.phins.nmea_emulator.PhinsNmeaEmulator`, CR LF line ends. In the *realistic* stream
attitude, position, velocity and time change every burst while status words, std devs and heave
stay put, as they do on a navigating PHINS; in the *all-unique* stream those change every burst
too, so no sentence ever repeats (the framer's decode cache never hits). The streaming framer is
fed 64 KiB chunks and returns a Frame with a decoded Message per sentence (dropped after
counting, as a logger would); the batch decoder returns SI columns per sentence type and the
epochs. Baselines, in the same process:

* pynmea2 — what a user would pick: ``pynmea2.NMEAStreamReader`` fed the same 64 KiB chunks
  (as text), each sentence parsed with its checksum checked, then every field as a number
  (``float``; the status words ``int(…, 16)``; letters skipped): parse + every field as a number;
* naive — the straightforward parser: a byte-at-a-time state machine that collects ``$ … *HH``,
  XORs the body as it goes and decodes the sentence with polecal's codec
  (:func:`acq.phins.nmea_codec.decode_body`), building the same Frame (timed on a twentieth).

Targets: streaming ≥ 200 000 sentences/s on one core (issue 3) and ≥ 2 × pynmea2 on both
streams (issue 17). Times are CPU seconds of this process (``time.process_time``): the one-core
throughput even while other jobs share the machine; each line is the best of 5 tries, polecal's
and the baselines' interleaved.
"""

from __future__ import annotations

import numpy as np

from acq.message import Frame
from acq.phins.nmea_codec import decode_body
from acq.phins.nmea_emulator import PhinsNmeaEmulator, nmea_burst
from acq.phins.nmea_framer import NmeaFramer, decode_capture
from acq.samples import NavSamples
from bench.common import Result, best_cpu_times

CHUNK = 64 * 1024

SENTENCES_PER_BURST = 13
TRIES = 5
_HEX_WORDS = frozenset(("ALGSTS", "STATUS", "HT_STS"))  # PIXSE status words, hexadecimal


def _samples(n_bursts: int, seed: int) -> NavSamples:
    """A vehicle on a lawn-mower leg at 20 Hz with roll and pitch oscillations."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_bursts) / 20.0
    heading = np.radians(90.0 + 20.0 * np.sin(2 * np.pi * t / 600.0))
    speed = 1.5 + 0.1 * rng.standard_normal(n_bursts)
    vel = np.column_stack([speed * np.cos(heading), speed * np.sin(heading), 0.05 * np.sin(t)])
    return NavSamples(
        t_s=t, utc_s=1.7e9 + t, roll_rad=np.radians(2.0 * np.sin(2 * np.pi * t / 7.0)),
        pitch_rad=np.radians(1.0 * np.sin(2 * np.pi * t / 11.0)), heading_rad=heading,
        rates_b_radps=np.zeros((n_bursts, 3)), vel_ned_mps=vel, accel_b_mps2=np.zeros((n_bursts, 3)),
        lat_deg=41.5 + np.cumsum(vel[:, 0]) / 20.0 / 111_000.0,
        lon_deg=-70.7 + np.cumsum(vel[:, 1]) / 20.0 / 83_000.0, depth_m=1500.0 + np.cumsum(vel[:, 2]) / 20.0)


def make_stream(n_bursts: int, unique: bool = False, seed: int = 0) -> bytes:
    """``n_bursts`` standard bursts; ``unique``: std devs, heave and status words change every burst."""
    emulator = PhinsNmeaEmulator(_samples(n_bursts, seed), rate_hz=20.0)
    if not unique:
        return emulator.poll(float("inf"))
    rng = np.random.default_rng(seed + 1)
    bursts = []
    for k in range(len(emulator)):
        values = emulator.epoch_values(k)
        values.update(heading_std_rad=rng.uniform(1e-4, 1e-3), roll_std_rad=rng.uniform(1e-5, 1e-4),
                      pitch_std_rad=rng.uniform(1e-5, 1e-4), pos_std_m=rng.uniform(0.5, 5.0, 3),
                      vel_std_ned_mps=rng.uniform(0.01, 0.1, 3), surge_m=rng.normal(0, 0.1),
                      sway_m=rng.normal(0, 0.1), heave_m=rng.normal(0, 0.1), algo_status=k,
                      system_status=k << 32 | k, ht_status=k)
        bursts.append(nmea_burst(values))
    return b"".join(bursts)


def naive_parse(data: bytes) -> list[Frame]:
    """The baseline: one byte at a time, XOR as it goes, the same codec for the fields."""
    frames: list[Frame] = []
    body = bytearray()
    state, ck, start, hexdigits = 0, 0, 0, ""
    for i, b in enumerate(data):
        if b == 0x24:  # '$' always starts over
            state, ck, start = 1, 0, i
            body.clear()
        elif state == 1:
            if b == 0x2A:  # '*'
                state, hexdigits = 2, ""
            elif 0x20 <= b < 0x7F:
                body.append(b)
                ck ^= b
            else:
                state = 0
        elif state == 2:
            hexdigits += chr(b)
            if len(hexdigits) == 2:
                state = 0
                if int(hexdigits, 16) == ck:
                    end = i + 1
                    while end < len(data) and end < i + 3 and data[end] in (0x0D, 0x0A):
                        end += 1
                    frames.append(Frame(data[start:end], decode_body(body.decode("ascii")), start))
    return frames


def pynmea2_parse(data: bytes) -> int:
    """The pynmea2 baseline (module docstring): sentences parsed, every field read as a number."""
    import pynmea2

    reader, sentences, count = pynmea2.NMEAStreamReader(errors="ignore"), [], 0
    for i in range(0, len(data), CHUNK):
        for msg in reader.next(data[i:i + CHUNK].decode("ascii", "replace")):
            fields = msg.data
            if isinstance(msg, pynmea2.ProprietarySentence):  # "$PIXSE,ATITUD,…": data = ["E", "ATITUD", …]
                sub, fields = fields[1], fields[2:]
                if sub in _HEX_WORDS:
                    sentences.append((msg, [int(f, 16) for f in fields]))
                    continue
            sentences.append((msg, [float(f) for f in fields if f and not f.isalpha()]))
        count += len(sentences)
        sentences.clear()  # dropped after each chunk, as the framer's frames are
    return count


def _stream(data: bytes) -> int:
    framer = NmeaFramer()
    count = 0
    for i in range(0, len(data), CHUNK):
        count += len(framer.feed(data[i:i + CHUNK]))
    return count + len(framer.flush())


def run(quick: bool = False) -> list[Result]:
    n_bursts = 2_000 if quick else 20_000
    n = n_bursts * SENTENCES_PER_BURST
    results = []
    for label, unique in (("realistic", False), ("all-unique", True)):
        data = make_stream(n_bursts, unique=unique)
        base_data = data[:len(data) // 20]
        if _stream(data) != n or len(decode_capture(data)["epoch"]["offset"]) != n_bursts:
            raise AssertionError("bench stream did not decode completely")
        if [f.raw for f in naive_parse(base_data)] != [f.raw for f in NmeaFramer().feed(base_data)]:
            raise AssertionError("baseline and framer disagree")
        n_base = len(naive_parse(base_data))
        if pynmea2_parse(data) != n:
            raise AssertionError("pynmea2 did not parse every sentence")
        t = best_cpu_times({"naive": lambda b=base_data: naive_parse(b), "pynmea2": lambda d=data: pynmea2_parse(d),
                            "streaming": lambda d=data: _stream(d), "batch": lambda d=data: decode_capture(d)},
                           TRIES)
        naive, pynmea2 = n_base / t["naive"], n / t["pynmea2"]
        note = f"{label}: {n} sentences, {n_bursts} bursts, {len(data) / 1e6:.1f} MB"
        results += [
            Result(f"nmea streaming framer + decode ({label}) vs pynmea2", n / t["streaming"], "sentences/s",
                   pynmea2, "≥ 2 × pynmea2", note, TRIES),
            Result(f"nmea streaming framer + decode ({label}) vs naive", n / t["streaming"], "sentences/s", naive,
                   "≥ 200,000", note, TRIES),
            Result(f"nmea batch decode_capture + epochs ({label}) vs pynmea2", n / t["batch"], "sentences/s",
                   pynmea2, "", note, TRIES),
        ]
    return results


if __name__ == "__main__":
    from bench.common import report

    report(run())
