"""Pole flex: a damped resonator in the small tilt δθ of the pole about its pivot (DESIGN.md §5.5, §6).

Per axis of ``b``::

    δθ̈ + 2ζω_n δθ̇ + ω_n² δθ = u(t)

The forcing ``u`` (rad/s²) is the vehicle motion felt by a tip mass on a rod of length
``L = |l − p|`` from the pivot — in the vehicle frame it sees the effective field
``−f_p − α×d − ω×(ω×d)`` (``f_p`` the specific force at the pivot, ``d = l − p``), whose torque
over the tip's moment of inertia is::

    u_vehicle = −d×(f_p − f_rest)/L² − α_⊥ − (ω·d)(d×ω)/L²

(``f_rest = [0, 0, −g]``: the static sag at level trim belongs to the mount, not to δθ;
``α_⊥`` is α without its component along d) — plus a random forcing, band-limited noise
scaled to a stationary RMS tilt (:func:`random_forcing`). Both act perpendicular to the pole
(no torsion), so δθ ⟂ d.

Discretisation: ``u`` is sampled on a uniform internal grid and is *defined* as the linear
interpolation of those samples. With ``λ = −ζω_n + iω_d`` the complex mode
``η = δθ̇ − λ̄ δθ`` obeys ``η̇ = λη + u`` exactly, so its solution over a step with linear
input is closed form (``η(s) = e^{λs}η_k + u_k I₀(s) + (u_{k+1} − u_k) I₁(s)/h``); the grid
recursion runs through :func:`scipy.signal.lfilter` and any time in between is evaluated
exactly from the grid state before it. ``δθ = Im η / ω_d``, ``δθ̇ = Re η − ζω_n δθ``,
``δθ̈`` from the equation of motion: the flex trajectory is C2 and exactly consistent.

The flex rotation is ``Exp(δθ)`` (``R_μb(t) = Exp(δθ) R_μb``); its angular velocity in b is
``ω_f = J_l(δθ) δθ̇`` (left Jacobian of SO(3)), and ``α_f = dω_f/dt`` (:func:`flex_rates`).

Other flex worlds (:class:`FlexModes`, all off by default): δθ is a sum of independent modes,
each such a resonator, so the trajectory stays C2 and exactly consistent —

* the random forcing's spectrum (:data:`SPECTRA`): ``resonant`` (the default above),
  ``broadband`` (the same forcing on a heavily damped pole, ζ = :data:`BROADBAND_DAMPING`: the
  tilt spectrum is flat from DC to about f_n instead of a peak) or ``narrowband`` (white noise
  through a peak filter of quality :data:`NARROWBAND_Q` at f_n, then the resonator: a nearly
  sinusoidal tilt whose amplitude and phase wander over ~Q/(π f_n) s);
* a second bending mode (its own frequency and RMS, the pole's damping, random forcing only);
* torsion: a resonator about the pole axis ``d̂`` (random forcing along ``d̂`` only).
"""

from __future__ import annotations

from math import factorial

import numpy as np
from scipy.signal import butter, iirpeak, lfilter

from fusion.sim import quat
from fusion.sim.errors import SimulationError
from fusion.sim.kinematics import cross, dot
from fusion.sim.trajectory import VehicleState

__all__ = ["BROADBAND_DAMPING", "G", "MAX_TILT_RAD", "NARROWBAND_Q", "SPECTRA", "FlexModes", "FlexResonator",
           "flex_rates", "random_forcing", "vehicle_forcing"]

G = 9.80665
"""Standard gravity, m/s² (down, NED +z)."""

MAX_TILT_RAD = 0.2
"""Largest flex tilt the small-flex series are used for (their truncation error < 1e-15 there)."""

SPECTRA = ("resonant", "broadband", "narrowband")
"""Spectra of the random flex forcing (module notes)."""
BROADBAND_DAMPING = 0.5
"""Damping ratio of the pole in the ``broadband`` world."""
NARROWBAND_Q = 30.0
"""Quality factor of the forcing's peak filter in the ``narrowband`` world."""

_TERMS = 8


def _coefficients(offset: int) -> np.ndarray:
    return np.array([(-1.0) ** k / factorial(2 * k + offset) for k in range(_TERMS)])


_C1 = _coefficients(2)   # (1 − cos θ)/θ²
_C2 = _coefficients(3)   # (θ − sin θ)/θ³
_DC1 = np.array([k * c for k, c in enumerate(_C1)])[1:]  # d c1 / d(θ²)
_DC2 = np.array([k * c for k, c in enumerate(_C2)])[1:]


def _series(coefs: np.ndarray, theta2: np.ndarray) -> np.ndarray:
    out = np.full_like(theta2, coefs[-1])
    for c in coefs[-2::-1]:
        out = out * theta2 + c
    return out[:, None]


def flex_rates(tilt: np.ndarray, rate: np.ndarray, accel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Angular velocity ω_f (N, 3) rad/s and acceleration α_f (N, 3) rad/s² of ``Exp(tilt)``, in b.

    ``ω_f = J_l(x)ẋ = ẋ + c₁ x×ẋ + c₂ x×(x×ẋ)`` and
    ``α_f = J_l(x)ẍ + ċ₁ x×ẋ + ċ₂ x×(x×ẋ) + c₂ ẋ×(x×ẋ)``, ``c₁ = (1 − cos θ)/θ²``,
    ``c₂ = (θ − sin θ)/θ³``, ``θ = |x|`` (series in θ², valid for θ ≤ :data:`MAX_TILT_RAD`).
    """
    x, v, a = tilt, rate, accel
    theta2 = np.einsum("ij,ij->i", x, x)
    c1, c2 = _series(_C1, theta2), _series(_C2, theta2)
    xdv = 2.0 * dot(x, v)[:, None]
    dc1, dc2 = _series(_DC1, theta2) * xdv, _series(_DC2, theta2) * xdv
    xv = cross(x, v)
    xxv = cross(x, xv)
    xa = cross(x, a)
    omega = v + c1 * xv + c2 * xxv
    alpha = a + c1 * xa + c2 * cross(x, xa) + dc1 * xv + dc2 * xxv + c2 * cross(v, xv)
    return omega, alpha


def vehicle_forcing(state: VehicleState, pivot: np.ndarray, pole: np.ndarray) -> np.ndarray:
    """Forcing (N, 3) rad/s², b, of the vehicle motion on the pole ``pole = l − p`` (module docstring)."""
    omega, alpha = state.omega_b, state.alpha_b
    length2 = float(pole @ pole)
    g_w = np.array([0.0, 0.0, G])
    f_b = quat.rotate_inv(state.q_bw, state.accel_ned - g_w)
    f_pivot = f_b + cross(alpha, pivot) + cross(omega, cross(omega, pivot))
    f_pivot[:, 2] += G  # minus f_rest = [0, 0, −g]
    along = pole / np.sqrt(length2)
    alpha_perp = alpha - (alpha @ along)[:, None] * along
    d_cross_omega = cross(np.broadcast_to(pole, omega.shape), omega)
    return (-cross(np.broadcast_to(pole, f_pivot.shape), f_pivot) / length2 - alpha_perp
            - (omega @ pole)[:, None] * d_cross_omega / length2)


def _forcing_filter(spectrum: str, freq_hz: float, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """IIR filter (b, a) that shapes white noise into the random forcing of ``spectrum``."""
    if spectrum == "narrowband":
        return iirpeak(freq_hz, NARROWBAND_Q, fs=rate_hz)
    return butter(2, min(3.0 * freq_hz, 0.25 * rate_hz), fs=rate_hz)


def mode_damping(spectrum: str, damping: float) -> float:
    """Damping ratio of the bending resonator in the world of ``spectrum``."""
    return max(damping, BROADBAND_DAMPING) if spectrum == "broadband" else damping


def random_forcing(rng: np.random.Generator, n: int, pole: np.ndarray, freq_hz: float, damping: float,
                   rate_hz: float, rms_tilt_rad: float, spectrum: str = "resonant",
                   torsion: bool = False) -> np.ndarray:
    """Random forcing (n, 3) rad/s² on the grid, ⟂ the pole, giving a stationary RMS |δθ| of ``rms_tilt_rad``.

    White noise through a 2nd-order Butterworth low-pass at ``min(3 f_n, rate/4)``: a
    broadband excitation of the resonance whose own acceleration stays band-limited (a
    white forcing would put grid-rate noise straight into the tip acceleration). Scale:
    for unit white input per axis the steady-state tilt variance per bending axis is the sum
    of squares of the grid impulse response of low-pass + resonator; two bending axes share
    ``rms_tilt_rad²``. ``spectrum`` (:data:`SPECTRA`) picks the forcing filter
    (``narrowband``: a peak filter at f_n); ``damping`` is the resonator's. ``torsion``: the
    forcing acts along the pole instead (one axis carries ``rms_tilt_rad²``).
    """
    b, a = _forcing_filter(spectrum, freq_hz, rate_hz)
    w = 2.0 * np.pi * freq_hz
    decay = max(1.0 / damping, NARROWBAND_Q / np.pi if spectrum == "narrowband" else 0.0) / w
    settle = int(max(10.0 * decay, 10.0) * rate_hz)  # ten decay times of the slowest pole
    impulse = np.zeros((settle, 1))
    impulse[0] = 1.0
    response = FlexResonator(freq_hz, damping, rate_hz, lfilter(b, a, impulse, axis=0), check=False)
    variance = float(np.sum((response.eta.imag / response.wd) ** 2))
    u = lfilter(b, a, rng.standard_normal((n, 3)), axis=0)
    along = pole / np.linalg.norm(pole)
    if torsion:
        return (u @ along)[:, None] * along * (rms_tilt_rad / np.sqrt(variance))
    u *= rms_tilt_rad / np.sqrt(2.0 * variance)
    return u - (u @ along)[:, None] * along


class FlexResonator:
    """Exact solution of the resonator for forcing ``u_grid`` (M, 3) on the grid ``k / rate_hz``.

    ``check``: raise :class:`SimulationError` when the tilt exceeds :data:`MAX_TILT_RAD`.
    """

    def __init__(self, freq_hz: float, damping: float, rate_hz: float, u_grid: np.ndarray,
                 check: bool = True):
        self.w, self.zeta, self.h = 2.0 * np.pi * freq_hz, damping, 1.0 / rate_hz
        self.wd = self.w * np.sqrt(1.0 - damping**2)
        self.lam = complex(-damping * self.w, self.wd)
        self.u = np.ascontiguousarray(u_grid, dtype=float)
        i0, i1 = self._integrals(np.array([self.h]))
        drive = np.zeros(self.u.shape, dtype=complex)
        drive[1:] = self.u[:-1] * (i0 - i1 / self.h) + self.u[1:] * (i1 / self.h)
        self.eta = lfilter([1.0], [1.0, -np.exp(self.lam * self.h)], drive, axis=0)
        tilt = self.eta.imag / self.wd
        peak = float(np.sqrt(np.max(np.einsum("ij,ij->i", tilt, tilt)))) if len(tilt) else 0.0
        if check and not peak <= MAX_TILT_RAD:
            raise SimulationError(f"pole flex tilt reached {peak:.3f} rad (limit {MAX_TILT_RAD} rad): "
                                  "lower flex_random_rms_rad or flex_vehicle_gain, or raise flex_freq_hz")

    def _integrals(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z = self.lam * s
        e = np.expm1(z)
        return e / self.lam, (e - z) / self.lam**2

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tilt δθ (N, 3) rad, rate δθ̇ (N, 3) rad/s, acceleration δθ̈ (N, 3) rad/s², b, at ``t`` (N,) s."""
        t = np.asarray(t, dtype=float)
        k = np.clip(np.floor(t / self.h).astype(np.int64), 0, len(self.u) - 2)
        s = t - k * self.h
        i0, i1 = self._integrals(s)
        u0, du = self.u[k], self.u[k + 1] - self.u[k]
        eta = np.exp(self.lam * s)[:, None] * self.eta[k] + u0 * i0[:, None] + du * (i1 / self.h)[:, None]
        tilt = eta.imag / self.wd
        rate = eta.real - self.zeta * self.w * tilt
        u = u0 + du * (s / self.h)[:, None]
        accel = u - 2.0 * self.zeta * self.w * rate - self.w**2 * tilt
        return tilt, rate, accel


class FlexModes:
    """The pole's tilt as the sum of independent resonator modes (module notes); called like one.

    ``modes``: the :class:`FlexResonator` of each mode. Raises :class:`SimulationError` when the
    summed tilt on the grid exceeds :data:`MAX_TILT_RAD`.
    """

    def __init__(self, modes: list[FlexResonator]):
        self.modes = list(modes)
        tilt = sum(m.eta.imag / m.wd for m in self.modes)
        peak = float(np.sqrt(np.max(np.einsum("ij,ij->i", tilt, tilt)))) if len(tilt) else 0.0
        if not peak <= MAX_TILT_RAD:
            raise SimulationError(f"pole flex tilt reached {peak:.3f} rad (limit {MAX_TILT_RAD} rad): lower "
                                  "flex_random_rms_rad, flex_mode2_rms_rad or flex_vehicle_gain, or raise flex_freq_hz")

    def __call__(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tilt δθ (N, 3) rad, rate δθ̇ (N, 3) rad/s, acceleration δθ̈ (N, 3) rad/s², b, at ``t`` (N,) s."""
        parts = [m(t) for m in self.modes]
        if len(parts) == 1:
            return parts[0]
        return tuple(sum(p[i] for p in parts) for i in range(3))
