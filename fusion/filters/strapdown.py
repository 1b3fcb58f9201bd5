"""Complementary strapdown velocity: the PHINS at low frequency, the GX3 accelerometers above (DESIGN.md §5.10).

The fused Microstrain velocity of report eq. 2.4, ``v_c = v_b,w + R_bw (ω_b × l + Δv_b)``,
carries the PHINS velocity's own error whole: white per epoch (3 mm/s RMS, reference levels),
cubic-spline interpolated to the GX3 samples, it is most of the error of ``v_c`` above 0.1 Hz
(4.8 mm/s total on a simulated NMEA dive against 1.4 mm/s of Δv error), and the Δv filter
cannot see it (it estimates a *difference* from the PHINS). The GX3's own accelerometers
measure the same velocity's derivative with a noise that falls as 1/f once integrated:

    v_s(t) = ∫ a_μ,w dt,   a_μ,w = R_bw Exp(δθ) R_μb (f̃_μ − b_a) + g_ned        (strapdown, NED)

with the PHINS attitude, the filter's flex tilt δθ and accelerometer bias b_a (no PHINS
specific force, no α_b — nothing derived from an NMEA PHINS). The difference ``d = v_c − v_s``
holds no motion at all, only the PHINS and Δv errors (wide-band) minus the strapdown's drift
(integrated accelerometer noise, and a slowly varying acceleration error: bias left over,
gravity through tilt and mount errors). Modelling the drift per NED axis as

    d/dt e = a + w_a (intensity q_v),   d/dt a = w_b (intensity q_b)

and ``d`` as ``e + c`` plus white noise of variance ``σ²`` per PHINS epoch, where ``c`` is the Δv
filter's error: not white — its slow part is the pole tilt the displacement prior leaves free,
correlated over that prior's ``T_c`` — so a first-order Gauss–Markov state of variance ``σ_Δv²``
(the Δv smoother's covariance per row, turned from b into NED: ``diag(R_bw P_Δv R_bwᵀ)``, DESIGN.md §3)
and correlation time ``τ_c = T_c`` (DESIGN.md §5.9: errors that follow
the pole's tilt are not white, and a white model overstates what averaging buys). Taken as white
(as before), it was averaged down over the many PHINS epochs below the crossover, and the blend's σ
came out 1.3–2.3 × too small on Std Bin dives (RMS z 1.27 on 0.2° at 3 Hz, 1.54 with a GX3 twice as
noisy as configured, 2.34 with a clean PHINS velocity; now 1.06, 1.20, 1.07; bench/RESULTS.md
``motion``). Taken axis for axis from b (as before the rotation), a vehicle heading east gave N the
pole's along-axis Δv variance and E its cross-axis one: with a clean PHINS velocity z was 2.0 on N,
1.1 on E (1.38 over the three). A Kalman filter and RTS smoother over ``d`` (sampled once per PHINS
epoch, DESIGN.md §5.8; streaming with a fixed lag, :class:`VelocityBlend`) estimate ``e``; the output ``v_s + ê`` is
the complementary filter of the two: PHINS below the crossover ``f_c ≈ (q_v f_p / σ²)^{1/2} / 2π``
(≈ 0.1 Hz at 5 Hz NMEA, 0.2 Hz at 20 Hz Std Bin), the GX3 above, with the weights the noise levels
set. ``σ²`` and ``q_v`` are measured per axis from ``d`` itself (:func:`structure_fit`, at fixed
row counts so the result does not depend on how a run is cut): the configured 3 mm/s is a bound — a
DVL-aided PHINS is often far better — and the crossover should follow what the data hold; ``q_v``
is floored at ``β N_a² + g² σ_θ²/f_p`` (accelerometer white noise, PHINS attitude noise through
gravity), then the flex-tilt term below is added. The ADV head's velocity gets the same
translational correction ``v_s + ê − v_c`` (the PHINS error is common to every point of the rigid
vehicle; the pole's rotation part is Δv's). 1σ: the smoother's ``e`` variance (and, for the head,
what its rotation part adds, from the Δv covariance, and the torsion term below).

What ``d`` cannot show, and the model therefore takes from the noise model (1σ honesty, issue 15):

* Flex-tilt error through gravity (DESIGN.md §5.5: ``R_μb(t) = Exp(δθ) R_μb``). The filter's
  tilt is fixed by the GX3 specific force against the PHINS one, ``f_b``, so below the tilt
  states' bandwidth ``g δθ̂`` carries the error of ``f_b`` and ``a_μ,w`` carries it on the
  horizontal axes: the strapdown drifts with intensity ``N_f²`` (``phins_accel_white_mps2_rthz``,
  for an NMEA PHINS the widened density of the velocity differentiated,
  :func:`fusion.model.nav_derived.derived_noise`). With an NMEA PHINS that error *is* the PHINS
  velocity noise differentiated: it appears in ``v_s`` as the PHINS noise low-passed and cancels
  from ``d`` (which is then blind to it) while it stays in ``v_s + ê``. Added to ``q_v`` on N and
  E (the vertical is untouched by a small tilt), it moves the crossover to where the strapdown
  really is better; on the 600 s NMEA dives of bench/RESULTS.md ``motion`` it lowers the RMS z
  of ``v_mu`` from 1.53–1.63 to 1.11–1.18 and the error from 2.17 to 2.01 mm/s (flex 0.2° at 3 Hz).
* The GX3's accelerometer white noise ``N_a``: the Δv filter integrates the same accelerometers,
  so it is common to ``v_c`` and ``v_s`` and cancels from ``d`` as well. The configured density
  is scaled by the Δv filter's measured measurement-noise scale ``β`` (:mod:`fusion.filters.monitor`,
  the NIS of the same IMU's gyros; DESIGN.md §5, the report's safety factors adapted from
  innovation statistics) — the one data-driven measure of how far this IMU is from its datasheet;
  taking it for the accelerometers too is an assumption (the same unit, the same electronics),
  which on a GX3 twice as noisy as configured (β = 4) lowers the RMS z from 2.0 to 1.5.
* Torsion of the pole (DESIGN.md §5.10, the pole's modes between the two sensors). The head's
  rotation part (:func:`fusion.model.deltas.head_delta_v`) bends the pole without torsion; a twist
  rate ``ω_t`` about the pole axis ``ê`` moves a head off that axis (``r_a⊥``) at
  ``R_bw (ê × r_a⊥) ω_t``, which no state holds. The GX3 sees the twist: its rate about ``ê``
  relative to the PHINS, ``ê·(R_μb(ω̃_μ − b_g) − ω_b)``, is ``ω_t`` plus gyro noise. Its running
  mean square (:data:`TORSION_WINDOW_S`, causal, so it does not depend on the chunking) less the
  noise's variance (``β N_g²/Δt`` of the GX3, ``N_ω² f_p`` of the PHINS or derived rates, DESIGN.md
  §5: σ² = Ω/Δt) is the twist's variance; ``|R_bw (ê × r_a⊥)|²`` times it is added to the head's
  variance. Only the σ: the raw rate × ``r_a⊥`` as a correction would add ~1 mm/s of gyro noise
  to every head velocity to remove 2 mm/s of twist in the one world that has it.

The pole's motion above 10 Hz (a 5 Hz mode's forcing and harmonics) is near the GX3's Nyquist
frequency, where any step rule loses gain: the output adds :func:`bandlimited_correction`, which
makes ``v_s`` the integral of the samples' band-limited interpolant (10–50 Hz error 0.77 → 0.36
mm/s on 0.1° at 5 Hz, and RMS z 1.53 → 1.31 there and in the two-mode world; bench/RESULTS.md
``motion``). It has no gain at DC, so ``d`` and the drift filter go without it.

Known limit (tests/fusion/filters/test_flex_prior.py, a strict xfail): with an NMEA PHINS the Δv
smoother's σ follows the configured, widened input noise; on a rigid pole with a clean PHINS
velocity (0.1 mm/s, configured 3) it is 2 × the Δv error, and the blend's σ with it (z 0.56:
conservative). There the rigid-body formula is nearly exact, and the total target (0.6 × its
0.44 mm/s, 0.26) is what the best blend of every method in the run reaches with weights per
frequency band fitted to the truth itself (:func:`fusion.compare.bands.oracle_error`: 0.23 mm/s for
``v_mu``; 0.28 for ``v_adv`` against a target of 0.27; bench/RESULTS.md ``motion``); polecal, 0.54.
"""

from __future__ import annotations

import dataclasses
import math
from array import array
from dataclasses import dataclass

import numpy as np
from scipy.special import sici

from calib.rates import GRAVITY_MPS2
from fusion.errors import FusionError
from fusion.filters.full import FullOptions
from fusion.model.inputs import FusionInputs, Geometry
from fusion.model.noise import ImuNoise
from fusion.rowwise import diag_congruence, matvec, quat_matrix, rotate_by

FIT_LAG_S = 5.0
"""Longest lag of :func:`structure_fit`, s: the acceleration error of the strapdown (the flex tilt's
error through gravity) sits at the vehicle's 0.05–0.3 Hz motions, so it looks white over a few s."""

FIT_LAGS = 16
"""Lags of :func:`structure_fit`, geometrically spaced (the short ones hold σ², the long ones q_v; every lag
up to 5 s — 100 at 20 Hz — cost a median over the fit's rows each and told no more)."""

__all__ = ["StrapdownOptions", "VelocityBlend", "bandlimited_correction", "structure_fit", "strapdown_velocity"]


@dataclass(frozen=True)
class StrapdownOptions:
    """Tuning of the complementary stage (module docstring).

    phins_rate_hz : the PHINS epoch rate, Hz (sets how many independent velocity errors ``d``
        holds per second). accel_error_walk_mps3_rthz : ``√q_b``, how fast the strapdown's
        acceleration error may wander (left-over bias, gravity through tilt error), m/s³/√Hz.
    lag_s : fixed lag of the streaming smoother, s (its time constants are seconds: 60 s of later
        data make it exact to well under a µm/s).
    """

    phins_rate_hz: float = 20.0
    accel_error_walk_mps3_rthz: float = 2e-4
    lag_s: float = 60.0

    def __post_init__(self):
        for name in ("phins_rate_hz", "accel_error_walk_mps3_rthz", "lag_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise FusionError(f"strapdown option {name} must be positive, got {value!r}")


def world_acceleration(inputs: FusionInputs, geometry: Geometry, tilt: np.ndarray, accel_bias: np.ndarray,
                       R_bw: np.ndarray) -> np.ndarray:
    """``a_μ,w`` (N, 3) m/s², NED: the GX3 specific force (bias ``accel_bias`` (N, 3) m/s², μ, removed)
    turned into NED through the flex tilt ``tilt`` (N, 3) rad, b, the mount and the PHINS attitude
    ``R_bw`` (N, 3, 3, b → NED), gravity added (module docstring)."""
    f_b = (inputs.f_mu_mps2 - accel_bias) @ geometry.R_mu_b.T
    (f_tip,) = rotate_by(tilt, f_b)
    a = matvec(R_bw, f_tip)
    a[:, 2] += GRAVITY_MPS2
    return a


def strapdown_velocity(t_s: np.ndarray, accel: np.ndarray, history: tuple | None = None
                       ) -> tuple[np.ndarray, tuple]:
    """``v_s`` (N, 3) m/s: ``accel`` (N, 3) m/s² at times ``t_s`` (N,) integrated step by step with the
    third-order Adams–Moulton rule ``h (5a_k + 8a_{k−1} − a_{k−2})/12`` (as the Δv filter's inputs,
    :mod:`fusion.filters.model`; the trapezoid's ``(ωΔt)²/12`` would cost 0.4 mm/s on 0.2° of
    flex at 3 Hz, this rule ~0.04), the trapezoid after a start or an irregular step (above 10 Hz
    even this rule loses gain: :func:`bandlimited_correction`).
    ``history``: the previous call's (last two times, accelerations, last velocity), so that
    consecutive chunks integrate as one; the first call starts from 0. Returns ``v_s`` and the
    history for the next call."""
    t_s = np.asarray(t_s, dtype=float)
    if history is None:
        t_h, a_h, v0 = t_s[:1], accel[:1], np.zeros(3)
        t_all, a_all, first = t_s, accel, 1
    else:
        t_h, a_h, v0 = history
        t_all, a_all, first = np.concatenate([t_h, t_s]), np.concatenate([a_h, accel]), len(t_h)
    h = np.diff(t_all)
    regular = ~_irregular(h)
    inc = 0.5 * h[:, None] * (a_all[1:] + a_all[:-1])
    am3 = np.zeros(len(h), dtype=bool)
    am3[1:] = regular[1:] & regular[:-1]
    k = np.flatnonzero(am3)
    inc[k] = h[k, None] * (5.0 * a_all[k + 1] + 8.0 * a_all[k] - a_all[k - 1]) / 12.0
    if history is None:
        out = np.concatenate([v0[None], v0 + np.cumsum(inc, axis=0)])
    else:  # the increments after the history's last sample
        out = v0 + np.cumsum(inc[first - 1:], axis=0)
    keep = min(2, len(t_all))
    return out, (t_all[-keep:], a_all[-keep:], out[-1])


def _irregular(h: np.ndarray) -> np.ndarray:
    """Steps ``h`` (s) more than 25 % off their median: a gap or a late sample, where the fixed-step rules stop."""
    if not len(h):
        return np.zeros(0, dtype=bool)
    step = float(np.median(h))
    return np.abs(h - step) > 0.25 * step


BANDLIMITED_HALF_WIDTH = 32
"""Half-width M, samples, of the band-limited step integral (:func:`bandlimited_correction`): 0.32 s at
100 Hz; 16 or 128 change the 10–50 Hz error of the 5 Hz pole below by under 0.02 mm/s."""


def _bandlimited_kernel(half_width: int) -> np.ndarray:
    """``D_m``, m = −M … M−1 (M = ``half_width``): the FIR whose output, times the step, is the band-limited
    velocity less the Adams–Moulton one (:func:`bandlimited_correction`)."""
    j = np.arange(-half_width, half_width)
    w = (sici(-np.pi * j)[0] - sici(-np.pi * (j + 1))[0]) / np.pi  # ∫ over [k−1, k] of the sinc at k + j
    w *= np.hanning(2 * half_width + 2)[1:-1]
    w /= w.sum()
    am3 = np.zeros_like(w)
    am3[half_width - 2:half_width + 1] = np.array([-1.0, 8.0, 5.0]) / 12.0  # a_{k−2}, a_{k−1}, a_k
    return np.cumsum((w - am3)[::-1])[::-1]  # D_m = Σ_{j ≥ m} c_j, zero outside [−M, M−1]


_KERNEL = _bandlimited_kernel(BANDLIMITED_HALF_WIDTH)


def bandlimited_correction(t_s: np.ndarray, accel: np.ndarray) -> np.ndarray:
    """``δ`` (N, 3) m/s to add to :func:`strapdown_velocity`'s ``v_s`` so that it is the integral of the
    band-limited (Whittaker–Shannon) interpolant of the samples ``accel`` (N, 3) m/s² at ``t_s`` (N,) s.

    Any step rule is a low-order fit: at 100 Hz the Adams–Moulton rule's gain is 0.9 at 20 Hz and
    0.7 at 30 Hz, and a pole's tip moves there (the forcing and harmonics of a 5 Hz mode: 18.6 mm/s
    of 10–50 Hz velocity on 0.1° at 5 Hz, bench/RESULTS.md ``motion``), so 0.77 mm/s of it was
    missed. The band-limited increment over the step [k−1, k] is ``h Σ_j w_j a_{k+j}``,
    ``w_j = (Si(−πj) − Si(−π(j+1)))/π`` (the sinc's integral over the step; Hann-windowed to
    ±:data:`BANDLIMITED_HALF_WIDTH` samples, normalised to sum 1, symmetric about the step's middle
    like the Adams–Moulton weights, so both are exact on a linear acceleration and their difference
    ``c_j`` sums to zero). The velocity difference ``δ_k = h Σ_{i≤k} Σ_j c_j a_{i+j} = h Σ_m D_m a_{k+m}``,
    ``D_m = Σ_{j≥m} c_j``, is then a finite filter with no gain at DC: it moves no part of the drift
    the blend estimates. Zero within M samples of either end and of an irregular step (gap). It
    took the 10–50 Hz error there from 0.77 to 0.35 mm/s (0.345 with the GX3's noise off: what is
    left is not the integration)."""
    t_s = np.asarray(t_s, dtype=float)
    n, half = len(t_s), BANDLIMITED_HALF_WIDTH
    out = np.zeros((n, 3))
    if n < 2 * half + 1:
        return out
    h = np.diff(t_s)
    step = float(np.median(h))
    bad = np.concatenate([[1.0], _irregular(h).astype(float)])  # the step into sample k
    # window of sample k: samples k−M … k+M−1, steps into k−M+1 … k+M−1
    blocked = np.convolve(bad, np.ones(2 * half - 1), mode="full")[half - 1:half - 1 + n] > 0
    blocked[:half] = blocked[n - half:] = True
    for i in range(3):
        out[:, i] = step * np.correlate(np.pad(accel[:, i], (half, half - 1)), _KERNEL, mode="valid")
    out[blocked] = 0.0
    return out


class _Drift:
    """Per-axis Kalman filter over ``d`` at the measurement rows, kept for the fixed-lag RTS pass:
    per row ``t``, the step ``h`` into it, and per axis the predicted ``xp``, ``Pp`` and filtered
    ``x``, ``P``.

    States per axis ``[e, a, c]``: the strapdown's drift ``e`` and its rate ``a`` (white
    intensities ``q_v`` (3,), per row, and ``q_a``, scalar), and the Δv filter's error ``c``, first-
    order Gauss–Markov of variance ``var_c`` (3,), per row, and correlation time ``tau_c`` s
    (module docstring); ``d = e + c`` plus white noise of variance ``r`` (3,), per row.

    The three axes are independent three-state filters, so :meth:`update` runs one axis at a time
    through a call's rows with the state and the covariance's six distinct entries (it is symmetric)
    as local floats, the steps' Φ and Q terms computed for all rows at once in numpy: 7–10 µs a row
    (three axes), where a row held as lists cost 14–20 µs (72 000 rows an hour at 20 Hz) and numpy's
    (3, 3, 3) arrays per row ~30 µs of call overhead. Each row of an axis is kept as
    :data:`ROW` floats — ``xp`` (3), ``Pp`` (6), ``x`` (3), ``P`` (6), the covariances as
    (00, 01, 02, 11, 12, 22) — in one ``array('d')``, which numpy reads at once."""

    ROW = 18
    """Floats an axis keeps per row."""

    def __init__(self, q_a: float, tau_c: float):
        self.q_a, self.tau_c = q_a, tau_c
        self.t = array("d")
        self.h = array("d")
        self.rows = [array("d") for _ in range(3)]  # per axis, ROW floats a row
        self._last: list[tuple[float, ...]] | None = None  # per axis, x and P (6) of the last row

    def update(self, t: np.ndarray, d: np.ndarray, r: np.ndarray, q_v: np.ndarray, var_c: np.ndarray) -> None:
        """Rows at ``t`` (M,) s, in order after those held: ``d`` (M, 3) m/s, white measurement
        variances ``r`` (M, 3) m²/s², white intensities ``q_v`` (M, 3) m²/s³, Δv-error variances
        ``var_c`` (M, 3) m²/s².

        Per row, predict with Φ = [[1, h, 0], [0, 1, 0], [0, 0, φ]], φ = exp(−h/τ_c), and
        Q = q_v h E₀₀ + q_a [[h³/3, h²/2], [h²/2, h]] (e, a) + var_c (1 − φ²) E₂₂, then update with
        the measurement ``d`` of x₀ + x₂ (variance ``r``); the first row ever starts the filter at
        x = (d, 0, 0), P = diag(r, 1e-4, var_c)."""
        t = np.asarray(t, dtype=float)
        if len(t) == 0:
            return
        h = np.diff(t, prepend=self.t[-1] if self.t else t[0])
        phi = np.exp(-h / self.tau_c)
        q_a = self.q_a
        steps = [h.tolist(), phi.tolist(), (q_a * h * h / 2.0).tolist(), (q_a * h).tolist(),
                 (q_a * h**3 / 3.0).tolist(), (1.0 - phi * phi).tolist()]
        if self._last is None:  # a start: the prior, which the first row's prediction (h = 0: Φ = I, Q = 0) keeps
            self._last = [(float(d[0, i]), 0.0, 0.0, float(r[0, i]), 0.0, 0.0, 1e-4, 0.0, float(var_c[0, i]))
                          for i in range(3)]
        last = []
        for i in range(3):
            x0, x1, x2, p00, p01, p02, p11, p12, p22 = self._last[i]
            rows: list[float] = []
            for hk, fk, q01, q11, q00, decay, dk, rk, qk, ck in zip(
                    *steps, d[:, i].tolist(), r[:, i].tolist(), q_v[:, i].tolist(), var_c[:, i].tolist(), strict=True):
                # Φ P Φᵀ + Q on the six distinct entries
                t01 = p01 + hk * p11
                a00 = p00 + hk * p01 + hk * t01 + qk * hk + q00
                a01 = t01 + q01
                a02 = fk * (p02 + hk * p12)
                a11 = p11 + q11
                a12 = fk * p12
                a22 = fk * fk * p22 + ck * decay
                e, a, c = x0 + hk * x1, x1, fk * x2
                hp0, hp1, hp2 = a00 + a02, a01 + a12, a02 + a22  # P Hᵀ, H = [1, 0, 1]
                s = hp0 + hp2 + rk
                g0, g1, g2 = hp0 / s, hp1 / s, hp2 / s
                y = dk - e - c
                x0, x1, x2 = e + g0 * y, a + g1 * y, c + g2 * y
                p00, p01, p02 = a00 - g0 * hp0, a01 - g0 * hp1, a02 - g0 * hp2
                p11, p12, p22 = a11 - g1 * hp1, a12 - g1 * hp2, a22 - g2 * hp2
                rows += (e, a, c, a00, a01, a02, a11, a12, a22, x0, x1, x2, p00, p01, p02, p11, p12, p22)
            self.rows[i].extend(rows)
            last.append((x0, x1, x2, p00, p01, p02, p11, p12, p22))
        self._last = last
        self.t.extend(t.tolist())
        self.h.extend(h.tolist())

    def _held(self) -> np.ndarray:
        """The rows held, (M, 3, ROW): row, axis, floats."""
        return np.stack([np.array(rows).reshape(-1, self.ROW) for rows in self.rows], axis=1)

    def smoothed(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Times (M,), smoothed drift ``e`` (M, 3) and its variance (M, 3) at the rows held.

        RTS: with C_k = P_k Φᵀ Pp_{k+1}⁻¹, x̂_k = C_k x̂_{k+1} + (x_k − C_k xp_{k+1}) and
        P̂_k = C_k P̂_{k+1} C_kᵀ + (P_k − C_k Pp_{k+1} C_kᵀ): affine maps of the row after, composed
        backwards from the last row by a parallel prefix scan (:func:`_affine_scan`) over all rows
        and axes at once, in numpy."""
        held = self._held()
        m = len(held)
        xp, x = _vector(held[..., 0:3]), _vector(held[..., 9:12])
        Pp, P = _symmetric(held[..., 3:9]), _symmetric(held[..., 12:18])
        if m == 1:
            return np.array(self.t), x[0], P[0]
        h = np.array(self.h[1:])[:, None]
        phi = np.exp(-h / self.tau_c)
        q = tuple(part[:-1] for part in P)  # rows k = 0 … m−2, and the predictions into k + 1:
        after_xp, after_Pp = tuple(part[1:] for part in xp), tuple(part[1:] for part in Pp)
        P_PhiT = (q[0] + h * q[1], q[1], phi * q[2], q[3] + h * q[4], q[4], phi * q[5], q[6] + h * q[7], q[7],
                  phi * q[8])  # P_k Φᵀ, Φ = [[1, h, 0], [0, 1, 0], [0, 0, φ]]
        C = _matmul(P_PhiT, _inverse(after_Pp))
        b = _sub(tuple(part[:-1] for part in x), _matvec(C, after_xp))
        B = _sub(q, _congruence(C, after_Pp))
        A, b, B = _affine_scan(*(tuple(part[::-1] for part in parts) for parts in (C, b, B)))  # from row m−2 down
        last_x, last_P = tuple(part[-1:] for part in x), tuple(part[-1:] for part in P)
        e = np.concatenate([_add(_matvec(A, last_x), b)[0][::-1], last_x[0]])
        var = np.concatenate([_add(_congruence(A, last_P), B)[0][::-1], last_P[0]])
        return np.array(self.t), e, var

    def drop_before(self, t: float) -> None:
        """Forget the rows before the last one at or before ``t`` (that one stays, for interpolation)."""
        k = max(0, int(np.searchsorted(self.t, t, side="right")) - 1)
        for rows, width in ((self.t, 1), (self.h, 1), *((axis, self.ROW) for axis in self.rows)):
            del rows[:k * width]


# 3 × 3 matrices and 3-vectors held as tuples of their components' arrays ((…) each, row-major), so that
# the smoother's scan works on all rows and axes with plain array arithmetic (numpy's matmul on
# (…, 3, 3) stacks costs ~8 × as much).
_N = 3


def _vector(v: np.ndarray) -> tuple[np.ndarray, ...]:
    """Components of (…, 3) vectors."""
    return tuple(v[..., i] for i in range(_N))


def _symmetric(s: np.ndarray) -> tuple[np.ndarray, ...]:
    """Components, row-major, of symmetric 3 × 3 matrices held as (…, 6): (00, 01, 02, 11, 12, 22)."""
    return tuple(s[..., k] for k in (0, 1, 2, 1, 3, 4, 2, 4, 5))


def _inverse(a: tuple) -> tuple:
    """Inverses of symmetric positive-definite 3 × 3 matrices: the adjugate over the determinant, the
    matrices first scaled to a unit diagonal (S = D M D, M⁻¹ = D S⁻¹ D with D = diag(M)^−½), so that
    the covariances' very different units (m/s, m/s², the Δv error) do not meet in one product. The
    adjugate loses accuracy as the condition number grows (5e-7 at 1e6, where LAPACK keeps 5e-11):
    rows whose scaled determinant is below :data:`_ADJUGATE_DET_MIN` are inverted by
    :func:`numpy.linalg.inv` instead (a dive's scaled Pp has condition numbers ≤ 24)."""
    d = [1.0 / np.sqrt(a[4 * i]) for i in range(_N)]
    s01, s02, s12 = a[1] * d[0] * d[1], a[2] * d[0] * d[2], a[5] * d[1] * d[2]
    c00, c11, c22 = 1.0 - s12 * s12, 1.0 - s02 * s02, 1.0 - s01 * s01
    c01, c02, c12 = s02 * s12 - s01, s01 * s12 - s02, s01 * s02 - s12
    det = c00 + s01 * c01 + s02 * c02
    inv = (c00, c01, c02, c01, c11, c12, c02, c12, c22)
    out = tuple(inv[_N * i + j] * (d[i] * d[j] / det) for i in range(_N) for j in range(_N))
    poor = det < _ADJUGATE_DET_MIN
    if poor.any():
        exact = np.linalg.inv(np.stack([part[poor] for part in a], axis=-1).reshape(-1, _N, _N))
        for k, part in enumerate(out):
            part[poor] = exact[:, k // _N, k % _N]
    return out


_ADJUGATE_DET_MIN = 1e-6
"""Smallest determinant of a unit-diagonal matrix that :func:`_inverse` inverts by its adjugate (below,
condition numbers reach ~1e6)."""


def _add(p: tuple, q: tuple) -> tuple:
    return tuple(u + v for u, v in zip(p, q, strict=True))


def _sub(p: tuple, q: tuple) -> tuple:
    return tuple(u - v for u, v in zip(p, q, strict=True))


def _matmul(a: tuple, c: tuple) -> tuple:
    return tuple(a[_N * i] * c[j] + a[_N * i + 1] * c[_N + j] + a[_N * i + 2] * c[2 * _N + j]
                 for i in range(_N) for j in range(_N))


def _matvec(a: tuple, v: tuple) -> tuple:
    return tuple(a[_N * i] * v[0] + a[_N * i + 1] * v[1] + a[_N * i + 2] * v[2] for i in range(_N))


def _congruence(a: tuple, x: tuple) -> tuple:
    """A X Aᵀ."""
    t = _matmul(a, x)
    return tuple(t[_N * i] * a[_N * j] + t[_N * i + 1] * a[_N * j + 1] + t[_N * i + 2] * a[_N * j + 2]
                 for i in range(_N) for j in range(_N))


def _affine_scan(A: tuple, b: tuple, B: tuple) -> tuple[tuple, tuple, tuple]:
    """Inclusive scan of the maps g_j(y, X) = (A_j y + b_j, A_j X A_jᵀ + B_j), j = 0 … L−1 (components
    (L, …)): the composition g_j ∘ g_{j−1} ∘ … ∘ g_0 for every j, as (A, b, B) — with
    (A, b, B) ∘ (A', b', B') = (A A', A b' + b, A B' Aᵀ + B). Work-efficient (the odd–even recursion
    of Brent and Kung): compose neighbours pairwise, scan the L/2 pairs, then put each even map on the
    prefix before it — about 2L compositions in 2⌈log₂ L⌉ levels, where the doubling (Hillis–Steele)
    scan took L log₂ L: 22 → 10 ms for the 4200 rows of a window and its lag."""
    n = len(A[0])
    if n <= 1:
        return A, b, B
    half = n // 2
    evens, odds = (tuple(tuple(np.ascontiguousarray(part[start:2 * half:2]) for part in parts) for parts in (A, b, B))
                   for start in (0, 1))
    pairs = _affine_scan(*_compose(odds, evens))  # the prefixes ending at 1, 3, 5, …
    rest = len(range(2, n, 2))
    later = _compose(tuple(tuple(np.ascontiguousarray(part[2::2]) for part in parts) for parts in (A, b, B)),
                     tuple(tuple(part[:rest] for part in parts) for parts in pairs))  # at 2, 4, …
    out = []
    for firsts, odd, even in zip((A, b, B), pairs, later, strict=True):
        parts = []
        for first, o, e in zip(firsts, odd, even, strict=True):
            part = np.empty_like(first)
            part[0], part[1::2], part[2::2] = first[0], o, e
            parts.append(part)
        out.append(tuple(parts))
    return tuple(out)


def _compose(outer: tuple, inner: tuple) -> tuple[tuple, tuple, tuple]:
    """outer ∘ inner of affine maps (A, b, B), componentwise (:func:`_affine_scan`)."""
    (A, b, B), (A2, b2, B2) = outer, inner
    return _matmul(A, A2), _add(_matvec(A, b2), b), _add(_congruence(A, B2), B)


def structure_fit(d: np.ndarray, period_s: float, max_lag_s: float = FIT_LAG_S) -> tuple[np.ndarray, np.ndarray]:
    """``σ²`` (3,) m²/s² and ``q_v`` (3,) m²/s³ per axis from ``d`` (M, 3) m/s, one row per ``period_s``:
    the robust variance of ``d_{k+m} − d_k`` (1.4826 × median absolute difference, squared) is
    ``2σ² + q_v m Δt`` for a white error of variance σ² on a random walk of intensity q_v; a least-
    squares line over :data:`FIT_LAGS` lags spaced geometrically up to m Δt = ``max_lag_s`` gives both
    (clipped at ≥ 0)."""
    longest = max(2, int(round(max_lag_s / period_s)))
    lags = np.unique(np.rint(np.geomspace(1, longest, min(longest, FIT_LAGS))).astype(np.int64))
    lags = lags[lags < len(d)]
    if len(lags) < 2:
        raise FusionError(f"the velocity blend needs more than {len(d)} rows to fit its noise")
    axes = np.ascontiguousarray(np.asarray(d, dtype=float).T)  # (3, M)
    D = np.array([(1.4826 * _median_abs(axes[:, m:] - axes[:, :-m])) ** 2 for m in lags])  # (L, 3)
    A = np.stack([np.full(len(lags), 2.0), lags * period_s], axis=1)
    coef, *_ = np.linalg.lstsq(A, D, rcond=None)
    return np.maximum(coef[0], 0.0), np.maximum(coef[1], 0.0)


def _median_abs(x: np.ndarray) -> np.ndarray:
    """``np.median(np.abs(x), axis=1)`` of ``x`` (K, M), to the last bit, overwriting ``x``: one
    partition of each contiguous row at its upper middle element, the lower one the largest before
    it — a quarter of the time of ``np.median``, which partitions at both (:func:`structure_fit`, the
    blend's largest cost: 0.48 s of a 1-hour dive)."""
    np.abs(x, out=x)
    if not np.isfinite(x).all():
        return np.median(x, axis=1)  # its NaN rule
    n = x.shape[1]
    half = n // 2
    x.partition(half, axis=1)
    upper = x[:, half]
    return upper if n % 2 else (x[:, :half].max(axis=1) + upper) / 2.0


TORSION_WINDOW_S = 10.0
"""Time constant of the running mean of the GX3's rate about the pole axis, s (:meth:`VelocityBlend._torsion`):
many periods of the pole's modes (1–5 Hz), short against how a sea state changes."""

BLENDED = ("v_mu_ned_mps", "v_adv_ned_mps", "sigma_v_mu_ned_mps", "sigma_v_adv_ned_mps")
"""Result columns the blend replaces."""
FIT_AT = frozenset((40, 80, 160, 320))
"""Row counts at which the noise is first fitted (then every :data:`FIT_EVERY` rows)."""
FIT_EVERY = 600
FIT_ROWS_MAX = 6000
"""Rows the fit looks back over (20 min at 5 Hz, 5 min at 20 Hz)."""


class VelocityBlend:
    """The complementary stage (module docstring) over result chunks as the Δv filter emits them:
    :meth:`push` each result chunk with its inputs, get back the blended chunks that are final
    (``lag_s`` of later data seen; None: everything held to :meth:`flush`, exact RTS).
    ``dv_error_correlation_s``: ``τ_c``, s, of the Δv filter's error — the full model's displacement
    prior's ``T_c`` (:attr:`fusion.filters.full.FullOptions.flex_correlation_s`; module docstring)."""

    def __init__(self, geometry: Geometry, noise: ImuNoise, options: StrapdownOptions | None = None, *,
                 exact: bool = False, dv_error_correlation_s: float = FullOptions().flex_correlation_s):
        self.geometry, self.noise = geometry, noise
        self.options = options = options or StrapdownOptions()
        self.exact = exact
        self.q_accel = noise.accel_white_mps2_rthz**2
        self.q_attitude = (GRAVITY_MPS2 * noise.phins_attitude_rad) ** 2 / options.phins_rate_hz
        self.sigma2 = np.full(3, noise.phins_velocity_mps**2)  # m²/s², per NED axis, until the first fit
        self.q_tilt = np.array([noise.phins_accel_white_mps2_rthz**2] * 2 + [0.0])  # m²/s³
        self.q_fit = np.zeros(3)  # m²/s³, until the first fit
        self.drift = _Drift(options.accel_error_walk_mps3_rthz**2, dv_error_correlation_s)
        self.held: list[tuple[object, np.ndarray, np.ndarray, np.ndarray]] = []
        """(result chunk, v_s, torsion variance, a_μ,w) of each chunk not yet emitted."""
        self.emitted_tail = (np.empty(0), np.empty((0, 3)))  # times, a_μ,w of the last emitted samples
        self.tail: tuple | None = None  # strapdown_velocity's history
        self.next_row_t = -np.inf
        self.rows_d = np.empty((0, 3))  # d at the rows, m/s: the last FIT_ROWS_MAX before the chunk, and its own
        self.count = 0
        pole = geometry.pole_m / np.linalg.norm(geometry.pole_m)
        head = geometry.adv_pole_m - (geometry.adv_pole_m @ pole) * pole  # head off the pole axis, m, b
        self.pole_axis, self.torsion_arm = pole, np.cross(pole, head)
        self.noise_step = 0.01  # GX3 step, s, until a chunk shows it
        self.torsion_power: float | None = None  # running mean of the axial rate², rad²/s²

    def _velocity(self, t: np.ndarray, a: np.ndarray) -> np.ndarray:
        v, self.tail = strapdown_velocity(t, a, self.tail)
        return v

    def push(self, inputs: FusionInputs, result) -> list:
        """Blended chunks that are final after ``result`` (rows = ``inputs``' rows)."""
        if len(result) == 0:
            return []
        if not np.array_equal(inputs.t_s, result.t_s):
            raise FusionError("velocity blend: the result rows are not the inputs' rows")
        R_bw = quat_matrix(inputs.q_b_to_w)  # the PHINS attitude, b → NED, of every row
        a = world_acceleration(inputs, self.geometry, result.flex_tilt_rad, result.accel_bias_mps2, R_bw)
        v_s = self._velocity(inputs.t_s, a)
        d_all = result.v_mu_ned_mps - v_s
        period = 1.0 / self.options.phins_rate_hz
        candidates = np.flatnonzero(inputs.t_s >= self.next_row_t - 1e-9)
        rows, next_t = [], self.next_row_t
        for n, t in enumerate(inputs.t_s[candidates].tolist()):  # one row per PHINS period
            if t >= next_t - 1e-9:
                rows.append(n)
                next_t = t + period * (1.0 - 1e-6)
        self.next_row_t = next_t
        picked = candidates[rows]
        t_rows, d_rows, beta = inputs.t_s[picked], d_all[picked], result.beta[picked]
        var_dv = diag_congruence(R_bw[picked], result.cov_dv_b[picked])  # Δv's covariance is in b; d in NED
        self.rows_d = np.concatenate([self.rows_d[-FIT_ROWS_MAX:], d_rows])
        first = len(self.rows_d) - len(picked)  # where this chunk's rows start in rows_d
        counts = self.count + 1 + np.arange(len(picked))  # each row's count: a fit comes before its row
        fits = np.flatnonzero(np.isin(counts, list(FIT_AT)) | (counts % FIT_EVERY == 0)).tolist()
        start = 0
        for stop in fits + [len(picked)]:  # the rows up to the next fit, then that fit
            span = slice(start, stop)
            self.drift.update(t_rows[span], d_rows[span], np.broadcast_to(self.sigma2, (stop - start, 3)),
                              self._intensity(beta[span]), var_dv[span])
            if stop < len(picked):
                self._fit(period, first + stop + 1)
            start = stop
        self.count += len(picked)
        self.held.append((result, v_s, self._torsion(inputs, result, R_bw), a))
        return [] if self.exact else self._emit(float(inputs.t_s[-1]) - self.options.lag_s)

    def _fit(self, period: float, upto: int) -> None:
        """σ_v² and q_v from the last :data:`FIT_ROWS_MAX` rows before row ``upto`` of ``rows_d``
        (:func:`structure_fit`), at fixed row counts (so the result does not depend on how the run
        is cut into chunks)."""
        sigma2, q_v = structure_fit(self.rows_d[max(0, upto - FIT_ROWS_MAX):upto], period)
        self.sigma2 = np.maximum(sigma2, 1e-10)
        self.q_fit = q_v

    def _intensity(self, beta: np.ndarray) -> np.ndarray:
        """q_v (M, 3) m²/s³ of rows with the Δv filter's measured white-noise scales ``beta`` (M,): the
        fit, floored by the GX3's accelerometer white noise (scaled by ``beta`` ≥ 1) and the PHINS
        attitude noise through gravity, plus the flex-tilt term the fit cannot see (module docstring)."""
        floor = np.maximum(beta, 1.0) * self.q_accel + self.q_attitude
        return np.maximum(self.q_fit[None, :], floor[:, None]) + self.q_tilt[None, :]

    def _torsion(self, inputs: FusionInputs, result, R_bw: np.ndarray) -> np.ndarray:
        """Variance (N, 3) m²/s², NED, the pole's torsion adds to the head velocity (module docstring):
        ``|R_bw (ê × r_a⊥)|²`` per axis (``R_bw`` (N, 3, 3) the PHINS attitude) times the axial rate's
        variance above its noise."""
        w = (inputs.omega_mu_radps - result.gyro_bias_radps) @ self.geometry.R_mu_b.T - inputs.omega_b_radps
        x = (w @ self.pole_axis) ** 2
        t = inputs.t_s
        dt = float(np.median(np.diff(t))) if len(t) > 1 else self.noise_step
        self.noise_step = dt
        noise = np.maximum(result.beta, 1.0) * self.noise.gyro_white_radps_rthz**2 / dt \
            + self.noise.phins_gyro_white_radps_rthz**2 * self.options.phins_rate_hz
        a = math.exp(-dt / TORSION_WINDOW_S)
        prev = float(noise[0]) if self.torsion_power is None else self.torsion_power
        from scipy.signal import lfilter  # at first use (fusion.filters.kalman: start-up)

        power, _ = lfilter([1.0 - a], [1.0, -a], x, zi=[a * prev])
        self.torsion_power = float(power[-1])
        arm = matvec(R_bw, np.broadcast_to(self.torsion_arm, (len(t), 3)))
        return arm**2 * np.maximum(power - noise, 0.0)[:, None]

    def _bandlimited(self, count: int) -> list[np.ndarray]:
        """:func:`bandlimited_correction` of the first ``count`` held chunks, one array each, with the
        samples around them as the filter's context (the last emitted ones before, the held ones after)."""
        half = BANDLIMITED_HALF_WIDTH
        t_before, a_before = self.emitted_tail
        after = self.held[count:]
        t_after = np.concatenate([np.empty(0)] + [res.t_s for res, *_ in after])[:half]
        a_after = np.concatenate([np.empty((0, 3))] + [a for *_, a in after])[:half]
        sizes = [len(res) for res, *_ in self.held[:count]]
        t_all = np.concatenate([t_before] + [res.t_s for res, *_ in self.held[:count]] + [t_after])
        a_all = np.concatenate([a_before] + [a for *_, a in self.held[:count]] + [a_after])
        end = len(t_before) + sum(sizes)  # the emitted samples are t_all[len(t_before):end]
        delta = bandlimited_correction(t_all, a_all)[len(t_before):end]
        self.emitted_tail = (t_all[:end][-half:], a_all[:end][-half:])
        return np.split(delta, np.cumsum(sizes)[:-1])

    def flush(self) -> list:
        """Everything still held, blended."""
        return self._emit(np.inf)

    def _emit(self, t_cut: float) -> list:
        ready = [i for i, (res, *_) in enumerate(self.held) if res.t_s[-1] <= t_cut]
        if not ready or not self.drift.t:
            return []
        t_rows, e, var_e = self.drift.smoothed()
        delta = self._bandlimited(ready[-1] + 1)
        out = []
        for (res, v_s, var_torsion, _), dv in zip(self.held[:ready[-1] + 1], delta, strict=True):
            t = res.t_s
            e_all = np.stack([np.interp(t, t_rows, e[:, i]) for i in range(3)], axis=1)
            var = np.stack([np.interp(t, t_rows, var_e[:, i]) for i in range(3)], axis=1)
            v = v_s + e_all + dv
            rot2 = np.maximum(res.sigma_v_adv_ned_mps**2 - res.sigma_v_mu_ned_mps**2, 0.0)
            out.append(dataclasses.replace(res, v_mu_ned_mps=v, v_adv_ned_mps=res.v_adv_ned_mps + v - res.v_mu_ned_mps,
                                           sigma_v_mu_ned_mps=np.sqrt(var),
                                           sigma_v_adv_ned_mps=np.sqrt(var + rot2 + var_torsion)))
        del self.held[:ready[-1] + 1]
        if self.held:
            self.drift.drop_before(float(self.held[0][0].t_s[0]))
        return out
