"""Clock discipline: per-sample cost, vectorised and offline throughput, against naive refits.

Stream: 100 Hz, device clock +50 ppm, latency 3 ms + uniform(0, 10 ms), 1 % of samples start
a 100 ms stall (FIFO burst after it). Baseline, in the same process: at every sample, refit a
least-squares line (``np.polyfit``) to the host−device offsets of the last 1000 samples — the
obvious "fit the offset" approach (timed on the first 20 000 samples). It is slower, and biased
by the mean latency, which is why polecal fits the lower envelope instead; the accuracy of both
is printed too. Every line is the best of 3 wall-clock tries, polecal's and the baseline's
interleaved.
"""

from __future__ import annotations

import numpy as np

from acq.clock.discipline import ClockDiscipline, discipline_offline
from bench.common import Result, best_times

BASE_S = 3e-3
TRIES = 3


def _stream(duration_s: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(device time, host arrival, earliest possible arrival) of a 100 Hz stream (s)."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * 100)
    t = 1000.0 + np.arange(n) / 100
    d = 7.0 + (t - t[0]) * (1 + 50e-6)
    arrival = t + BASE_S + rng.uniform(0, 10e-3, n)
    for i in np.flatnonzero(rng.random(n) < 0.01):
        j = np.searchsorted(t, t[i] + 0.1)
        arrival[i:j] = np.maximum(arrival[i:j], t[i] + BASE_S + 0.1)
    k = np.arange(n) * 0.4e-3
    return d, np.maximum.accumulate(arrival - k) + k, t + BASE_S


def _naive(d: np.ndarray, h: np.ndarray, window: int = 1000) -> np.ndarray:
    """Baseline: per sample, least-squares line through the last ``window`` offsets."""
    out = np.empty(len(d))
    o = h - d
    for i in range(len(d)):
        a = max(0, i - window + 1)
        if i - a < 2:
            out[i] = h[i]
            continue
        slope, icpt = np.polyfit(d[a:i + 1] - d[a], o[a:i + 1], 1)
        out[i] = d[i] + icpt + slope * (d[i] - d[a])
    return out


def _rms_after_60s(y: np.ndarray, ref: np.ndarray) -> float:
    return float(np.sqrt(np.mean((y - ref)[6000:] ** 2)))


def run(quick: bool = False) -> list[Result]:
    d, h, ref = _stream(120 if quick else 600)
    n = len(d)
    n_naive = 10_000 if quick else 20_000

    def scalar():
        cd = ClockDiscipline()
        return [cd.update(a, b) for a, b in zip(d.tolist(), h.tolist(), strict=True)]

    t = best_times({"naive": lambda: _naive(d[:n_naive], h[:n_naive]), "scalar": scalar,
                    "many": lambda: ClockDiscipline().update_many(d, h), "offline": lambda: discipline_offline(d, h)},
                   TRIES)
    t_scalar, t_many, t_off = t["scalar"], t["many"], t["offline"]
    naive_rate = n_naive / t["naive"]

    y_scalar = np.array(scalar())
    y_many = ClockDiscipline().update_many(d, h)
    y_off = discipline_offline(d, h).t_s
    d2, h2, ref2 = _stream(120, seed=1)
    y_naive = _naive(d2, h2)
    acc = (f"RMS error after 60 s: update {_rms_after_60s(y_scalar, ref) * 1e6:.1f} µs, update_many "
           f"{_rms_after_60s(y_many, ref) * 1e6:.1f} µs, offline {_rms_after_60s(y_off, ref) * 1e6:.1f} µs; "
           f"polyfit baseline {_rms_after_60s(y_naive, ref2) * 1e3:.2f} ms")
    return [
        Result("clock update() per sample", n / t_scalar, "samples/s", naive_rate,
               target="≫ 100 Hz", note=f"{t_scalar / n * 1e6:.2f} µs/sample", tries=TRIES),
        Result("clock update_many()", n / t_many, "samples/s", naive_rate,
               note=f"{t_many / n * 1e6:.3f} µs/sample", tries=TRIES),
        Result("discipline_offline()", n / t_off, "samples/s", naive_rate,
               note=f"{t_off / n * 1e6:.3f} µs/sample", tries=TRIES),
        Result("accuracy", _rms_after_60s(y_many, ref) * 1e6, "µs RMS", None, target="< 200 µs", note=acc),
    ]


if __name__ == "__main__":
    from bench.common import report

    report(run())
