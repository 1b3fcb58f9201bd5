"""Allan deviation of a static IMU log → the noise densities the filters use (issue 6 §2).

Overlapping Allan deviation of rate samples ``y`` (IEEE 952; reference/anchors.md §3), with
``θ`` the running integral (``θ_i = τ₀ Σ y``) and ``τ = m τ₀``:

    σ²(τ) = Σ_i (θ_{i+2m} − 2θ_{i+m} + θ_i)² / (2 τ² (N − 2m))

(:func:`allan_deviation`; the same estimator as ``allantools.oadev`` with ``data_type="freq"``).
The noise terms are fitted to the Allan *variance* as (:func:`fit_noise`)

    σ²(τ) = N²/τ + K² τ/3 + Σ_j σ_j² g(τ, T_j)

— white noise ``N`` (angle / velocity random walk, the −½ slope, its value at τ = 1 s), rate
random walk ``K`` (the +½ slope) and the bias instability as first-order Gauss–Markov
processes (report 3.2: "bias instability associated with Gauss–Markov process"), whose Allan
variance is ``g(τ, T) = (2T/τ)[1 − (T/2τ)(3 − 4e^{−τ/T} + e^{−2τ/T})]`` per unit variance, on a
grid of correlation times ``T_j`` — by non-negative least squares in relative terms, weighting
each τ by the number of independent blocks it holds. The Gauss–Markov part is reported as one
process with the same total variance ``σ²`` and random-walk intensity (``2σ²/T = Σ 2σ_j²/T_j``):
its correlation time ``T`` and its Allan peak ``B = 0.6174 σ`` — the "bias instability" that
:class:`fusion.model.noise.ImuNoise` (and the simulator) take. :func:`plot_allan` draws the log-log
plot with the fitted curves.

The record must be static: motion adds its own (non-stationary) variance and the fit turns it
into noise terms. :func:`static_motion` looks at 1-s means (``BLOCK_S``) and names the first
test a record fails: the gyro rate about its median (the bias; a static sensor's 1-s means stay
within the white noise of the block and the bias drift, far below ``RATE_LIMIT_RADPS`` or 8× the
block noise measured from the record's own sample-to-sample differences, whichever is larger),
the specific-force direction's tilt from its median (``TILT_LIMIT_RAD``: gravity keeps its
direction in a sensor at rest; tilt and rotations about horizontal axes show), and the
specific-force magnitude about its median (``FORCE_LIMIT_MPS2``: translation). The limits are
10–100× what the GX3's noise and bias drift give over hours and below the slowest vehicle
motion of a dive (roll oscillations of ~2°, 180° turns over 30 s). :func:`allan_from_static`
refuses a record that fails one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import nnls

from fusion.errors import FusionError
from fusion.model.noise import GM_ALLAN_PEAK, ImuNoise

__all__ = ["AllanFit", "AllanResult", "Motion", "NotStaticError", "allan_deviation", "allan_from_static", "fit_noise",
           "gauss_markov_avar", "plot_allan", "static_motion"]

BLOCK_S = 1.0
"""s, averaging block of the static test."""
RATE_LIMIT_RADPS = 0.01
"""rad/s, least limit on a 1-s mean gyro rate about the median (0.57 °/s)."""
TILT_LIMIT_RAD = math.radians(0.2)
"""rad, limit on the tilt of a 1-s mean specific force from the median direction."""
FORCE_LIMIT_MPS2 = 0.05
"""m/s², limit on a 1-s mean specific-force magnitude about the median."""
MIN_GRAVITY_MPS2 = 1.0
"""m/s²: below this median specific force (records of sensor errors alone) the direction tests are skipped."""


class NotStaticError(FusionError):
    """The record moved: an Allan analysis of it would report motion as noise."""


@dataclass(frozen=True)
class Motion:
    """Why a record is not static: the ``quantity`` tested, its largest ``value`` and the ``limit``
    (in ``unit``), the first and last moving block's times ``start_s``, ``end_s`` (s from the
    record's first sample) and the ``fraction`` of the blocks that moved."""

    quantity: str
    value: float
    limit: float
    unit: str
    start_s: float
    end_s: float
    fraction: float

    def message(self, origin_s: float = 0.0, origin: str = "the record start") -> str:
        """One sentence; times as seconds from ``origin`` (the record starts ``origin_s`` after it)."""
        return (f"not a static record: {self.quantity} reached {self.value:.3g} {self.unit} (limit for a sensor at "
                f"rest {self.limit:.3g} {self.unit}) between {origin_s + self.start_s:.1f} s and "
                f"{origin_s + self.end_s + BLOCK_S:.1f} s from {origin} ({100 * self.fraction:.0f} % of the "
                f"record moved); log the sensor at rest, or choose a still stretch with --window")


def _blocks(x: np.ndarray, n: int) -> np.ndarray:
    k = len(x) // n
    return x[: k * n].reshape(k, n, -1).mean(axis=1)


def static_motion(gyro_radps: np.ndarray, accel_mps2: np.ndarray, rate_hz: float) -> Motion | None:
    """The first static test (module notes) the record fails, or None when it is static.

    gyro_radps, accel_mps2 : (N, 3) rad/s and m/s² in μ, at ``rate_hz``.
    """
    n = max(1, int(round(BLOCK_S * rate_hz)))
    gyro, accel = np.asarray(gyro_radps, dtype=float), np.asarray(accel_mps2, dtype=float)
    if len(gyro) < 2 * n:
        return None
    g_blocks, f_blocks = _blocks(gyro, n), _blocks(accel, n)
    white = np.std(np.diff(gyro, axis=0), axis=0) / math.sqrt(2.0)  # per-sample white noise, rad/s
    block_noise = float(np.linalg.norm(white)) / math.sqrt(n)
    rate = np.linalg.norm(g_blocks - np.median(g_blocks, axis=0), axis=1)
    tests = [("the 1-s mean gyro rate about its median", rate, max(RATE_LIMIT_RADPS, 8.0 * block_noise), "rad/s")]
    force = np.median(f_blocks, axis=0)
    if np.linalg.norm(force) >= MIN_GRAVITY_MPS2:
        unit = force / np.linalg.norm(force)
        norms = np.linalg.norm(f_blocks, axis=1)
        tilt = np.degrees(np.arccos(np.clip(f_blocks @ unit / np.maximum(norms, 1e-12), -1.0, 1.0)))
        tests.append(("the tilt of the 1-s mean specific force from its median direction", tilt,
                      math.degrees(TILT_LIMIT_RAD), "°"))
        tests.append(("the 1-s mean specific-force magnitude about its median", np.abs(norms - np.median(norms)),
                      FORCE_LIMIT_MPS2, "m/s²"))
    for quantity, values, limit, unit_name in tests:
        moving = np.flatnonzero(values > limit)
        if moving.size:
            return Motion(quantity, float(values.max()), float(limit), unit_name, moving[0] * BLOCK_S,
                          moving[-1] * BLOCK_S, moving.size / len(values))
    return None


def _taus(n: int, rate_hz: float, per_decade: int) -> np.ndarray:
    """Averaging factors m (1 … N/3), about ``per_decade`` per decade, unique integers."""
    top = max(1, n // 3)
    m = np.unique(np.round(np.logspace(0.0, math.log10(top), max(2, int(per_decade * math.log10(top)) + 1))))
    return m.astype(np.int64)


def allan_deviation(rate: np.ndarray, rate_hz: float, m: np.ndarray | None = None, per_decade: int = 10
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Overlapping Allan deviation (module docstring) of ``rate`` (N,) or (N, k) sampled at ``rate_hz``.

    Returns ``taus`` (M,) s, ``adev`` (M,) or (M, k) in the unit of ``rate``, and the number of
    second differences at each τ (M,). ``m``: averaging factors (default: log-spaced up to N/3).
    """
    y = np.asarray(rate, dtype=float)
    if y.ndim not in (1, 2) or len(y) < 8 or not np.all(np.isfinite(y)):
        raise FusionError(f"Allan deviation needs ≥ 8 finite samples per channel, got shape {y.shape}")
    if not rate_hz > 0.0:
        raise FusionError(f"sample rate must be positive, got {rate_hz!r}")
    squeeze = y.ndim == 1
    y = y.reshape(len(y), -1)
    tau0 = 1.0 / rate_hz
    n = len(y)
    m = _taus(n, rate_hz, per_decade) if m is None else np.asarray(m, dtype=np.int64)
    if np.any(m < 1) or np.any(2 * m >= n):
        raise FusionError(f"averaging factors must be in [1, {(n - 1) // 2}]")
    theta = np.concatenate([np.zeros((1, y.shape[1])), np.cumsum(y, axis=0) * tau0])
    adev = np.empty((len(m), y.shape[1]))
    for i, mi in enumerate(m):
        d = theta[2 * mi:] - 2.0 * theta[mi:-mi] + theta[:-2 * mi]
        tau = mi * tau0
        adev[i] = np.sqrt(np.einsum("ij,ij->j", d, d) / (2.0 * tau**2 * len(d)))
    counts = n + 1 - 2 * m
    return m * tau0, adev[:, 0] if squeeze else adev, counts


def gauss_markov_avar(taus: np.ndarray, T: float) -> np.ndarray:
    """Allan variance (M,) of a unit-variance first-order Gauss–Markov process of correlation time ``T`` s."""
    r = np.asarray(taus, dtype=float) / T
    return (2.0 / r) * (1.0 - (3.0 - 4.0 * np.exp(-r) + np.exp(-2.0 * r)) / (2.0 * r))


@dataclass(frozen=True)
class AllanFit:
    """Fitted noise terms of one channel: ``white`` N (unit·√s), ``walk`` K (unit/√s), the bias
    instability ``instability`` B (unit, the Allan peak of its Gauss–Markov equivalent) with
    correlation time ``tau_s`` (NaN without one), and the fitted deviation ``model`` at the taus."""

    white: float
    walk: float
    instability: float
    tau_s: float
    model: np.ndarray


def fit_noise(taus: np.ndarray, adev: np.ndarray, duration_s: float, n_markov: int = 8,
              min_correlation_s: float = 10.0) -> AllanFit:
    """Fit ``N``, ``K`` and the Gauss–Markov terms (module docstring) to one channel's Allan deviation
    ``adev`` (M,) at ``taus`` (M,) s of a record ``duration_s`` long; ``n_markov`` correlation times
    log-spaced from ``min_correlation_s`` (shorter ones are indistinguishable from white noise at
    the τ that matter) to a third of the record."""
    taus, adev = np.asarray(taus, dtype=float), np.asarray(adev, dtype=float)
    avar = adev**2
    if np.any(avar <= 0.0) or not np.all(np.isfinite(avar)):
        raise FusionError("Allan deviation must be positive and finite to fit noise terms (constant data?)")
    # Relative error of an overlapping AVAR estimate ≈ 1/sqrt(number of independent τ-blocks).
    weight = np.sqrt(np.maximum(duration_s / taus - 1.0, 1.0)) / avar
    lo = max(min_correlation_s, taus[0])
    T = np.logspace(math.log10(lo), math.log10(max(duration_s / 3.0, 2.0 * lo)), n_markov)
    basis = np.column_stack([1.0 / taus, taus / 3.0] + [gauss_markov_avar(taus, Tj) for Tj in T])
    coef, _ = nnls(basis * weight[:, None], avar * weight)
    n2, k2, var = coef[0], coef[1], coef[2:]
    total = float(np.sum(var))
    tau = total / float(np.sum(var / T)) if total > 0.0 else float("nan")
    return AllanFit(math.sqrt(n2), math.sqrt(k2), GM_ALLAN_PEAK * math.sqrt(total), tau, np.sqrt(basis @ coef))


@dataclass(frozen=True)
class AllanResult:
    """Allan analysis of a static GX3 log: ``taus`` (M,) s, ``gyro_adev`` (M, 3) rad/s,
    ``accel_adev`` (M, 3) m/s², and the fits per axis (``gyro_fits``, ``accel_fits``)."""

    taus: np.ndarray
    gyro_adev: np.ndarray
    accel_adev: np.ndarray
    gyro_fits: tuple[AllanFit, ...]
    accel_fits: tuple[AllanFit, ...]
    duration_s: float

    def to_noise(self, base: ImuNoise | None = None) -> ImuNoise:
        """:class:`fusion.model.noise.ImuNoise` with the GX3 terms of the worst axis (the PHINS terms from
        ``base``, default the packaged config); the bias correlation time is the gyro's longest."""
        base = base or ImuNoise.from_config()
        g, a = self.gyro_fits, self.accel_fits
        taus = [f.tau_s for f in g + a if math.isfinite(f.tau_s)]
        return base.replace(gyro_white_radps_rthz=max(f.white for f in g),
                            gyro_bias_instability_radps=max(f.instability for f in g),
                            gyro_bias_walk_radps2_rthz=max(f.walk for f in g),
                            accel_white_mps2_rthz=max(f.white for f in a),
                            accel_bias_instability_mps2=max(f.instability for f in a),
                            accel_bias_walk_mps3_rthz=max(f.walk for f in a),
                            bias_instability_tau_s=max(taus) if taus else base.bias_instability_tau_s)

    def summary(self) -> str:
        """A few lines: the fitted terms per axis, in the units the config uses."""
        lines = [f"Allan deviation over {self.duration_s:.0f} s, averaging times τ = {self.taus[0]:.3g} … "
                 f"{self.taus[-1]:.0f} s"]
        for name, fits, units in (("gyro", self.gyro_fits, ("rad/s/√Hz", "rad/s", "rad/s²/√Hz")),
                                  ("accel", self.accel_fits, ("m/s²/√Hz", "m/s²", "m/s³/√Hz"))):
            for axis, f in zip("xyz", fits, strict=True):
                instability = (f"bias instability {f.instability:.3e} {units[1]} (correlation time {f.tau_s:.0f} s)"
                               if math.isfinite(f.tau_s) else "no bias instability seen in this record")
                lines.append(f"{name} {axis}: white {f.white:.3e} {units[0]}, {instability}, "
                             f"random walk {f.walk:.3e} {units[2]}")
        return "\n".join(lines)


def allan_from_static(gyro_radps: np.ndarray, accel_mps2: np.ndarray, rate_hz: float,
                      per_decade: int = 10, start_s: float = 0.0, origin: str = "the record start") -> AllanResult:
    """Allan deviations and noise fits of a static log: ``gyro_radps`` (N, 3) rad/s and ``accel_mps2``
    (N, 3) m/s² in μ, sampled at ``rate_hz``. The log must be long against the bias terms (hours).

    Raises :class:`NotStaticError` naming the motion (:func:`static_motion`) when the record moved;
    its times are seconds from ``origin``, which lies ``start_s`` before the first sample.
    """
    gyro, accel = np.asarray(gyro_radps, dtype=float), np.asarray(accel_mps2, dtype=float)
    if gyro.shape != accel.shape or gyro.ndim != 2 or gyro.shape[1] != 3:
        raise FusionError(f"gyro and accel must both be (N, 3), got {gyro.shape} and {accel.shape}")
    motion = static_motion(gyro, accel, rate_hz)
    if motion is not None:
        raise NotStaticError(motion.message(start_s, origin))
    taus, g_adev, _ = allan_deviation(gyro, rate_hz, per_decade=per_decade)
    _, a_adev, _ = allan_deviation(accel, rate_hz, per_decade=per_decade)
    duration = len(gyro) / rate_hz
    g_fits = tuple(fit_noise(taus, g_adev[:, i], duration) for i in range(3))
    a_fits = tuple(fit_noise(taus, a_adev[:, i], duration) for i in range(3))
    return AllanResult(taus, g_adev, a_adev, g_fits, a_fits, duration)


def plot_allan(result: AllanResult, path: str | Path) -> Path:
    """Write the log-log Allan plot (measured and fitted, per sensor and axis) to ``path`` (PNG, …)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, adev, fits, title, unit in ((axes[0], result.gyro_adev, result.gyro_fits, "gyro", "rad/s"),
                                        (axes[1], result.accel_adev, result.accel_fits, "accelerometer", "m/s²")):
        for i, (axis, fit) in enumerate(zip("xyz", fits, strict=True)):
            line, = ax.loglog(result.taus, adev[:, i], label=f"{axis} measured")
            ax.loglog(result.taus, fit.model, "--", color=line.get_color(), label=f"{axis} fit")
        ax.set_xlabel("τ (s)")
        ax.set_ylabel(f"Allan deviation ({unit})")
        ax.set_title(title)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    try:
        fig.savefig(path)
    except OSError as exc:
        raise FusionError(f"{path}: cannot write the Allan plot ({exc.strerror})") from None
    finally:
        plt.close(fig)
    return path
