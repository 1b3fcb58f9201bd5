"""fusion.filters.strapdown: the velocity blend's drift filter is the textbook Kalman filter and RTS smoother,
and its noise fit's median is numpy's.

Truth: the filter and smoother written out with full matrices per axis (Φ, Q, H = [1, 0, 1]: the drift,
its rate and the Gauss–Markov Δv error) in the plain form of the textbooks (Bar-Shalom, Li &
Kirubarajan §3.3, §8.6), on irregular steps with per-row measurement variances and intensities.
"""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from fusion.filters.strapdown import _affine_scan, _Drift, _inverse, _median_abs


def _textbook(t, d, r, q_v, q_a, var_c, tau):
    """Smoothed e (M,) and its variance (M,) of one axis."""
    H = np.array([[1.0, 0.0, 1.0]])
    xs, Ps, xps, Pps, Phis = [], [], [], [], []
    for k in range(len(t)):
        if k == 0:
            xp, Pp, Phi = np.array([d[0], 0.0, 0.0]), np.diag([r[0], 1e-4, var_c[0]]), np.eye(3)
        else:
            h = t[k] - t[k - 1]
            phi = np.exp(-h / tau)
            Phi = np.array([[1.0, h, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, phi]])
            Q = np.zeros((3, 3))
            Q[:2, :2] = q_v[k] * h * np.array([[1.0, 0.0], [0.0, 0.0]]) \
                + q_a * np.array([[h**3 / 3, h**2 / 2], [h**2 / 2, h]])
            Q[2, 2] = var_c[k] * (1.0 - phi**2)
            xp, Pp = Phi @ xs[-1], Phi @ Ps[-1] @ Phi.T + Q
        K = Pp @ H.T / (H @ Pp @ H.T + r[k])
        xs.append(xp + (K * (d[k] - H @ xp)).ravel())
        Ps.append((np.eye(3) - K @ H) @ Pp)
        xps.append(xp)
        Pps.append(Pp)
        Phis.append(Phi)
    x_s, P_s = xs[-1], Ps[-1]
    out_x, out_P = [x_s[0]], [P_s[0, 0]]
    for k in range(len(t) - 2, -1, -1):
        C = Ps[k] @ Phis[k + 1].T @ np.linalg.inv(Pps[k + 1])
        x_s = xs[k] + C @ (x_s - xps[k + 1])
        P_s = Ps[k] + C @ (P_s - Pps[k + 1]) @ C.T
        out_x.append(x_s[0])
        out_P.append(P_s[0, 0])
    return np.array(out_x[::-1]), np.array(out_P[::-1])


def test_the_drift_filter_and_smoother_are_the_textbook_ones():
    rng = np.random.default_rng(3)
    m, q_a = 600, 4e-8
    t = np.cumsum(rng.uniform(0.02, 0.3, m))
    d = np.cumsum(rng.normal(size=(m, 3)) * 1e-3, axis=0) + rng.normal(size=(m, 3)) * 3e-3
    r = rng.uniform(0.5, 2.0, (m, 3)) * 1e-5
    q_v = rng.uniform(0.5, 2.0, (m, 3)) * 1e-6
    var_c = rng.uniform(0.5, 2.0, (m, 3)) * 4e-6
    tau = 1.0
    drift = _Drift(q_a, tau)
    for rows in np.split(np.arange(m), [1, 37, 38, 250]):  # the rows in calls of 1, 36, 1, 212 and 350
        drift.update(t[rows], d[rows], r[rows], q_v[rows], var_c[rows])
    whole = _Drift(q_a, tau)  # one call: the same rows, bit for bit
    whole.update(t, d, r, q_v, var_c)
    for a, b in zip(whole.smoothed(), drift.smoothed(), strict=True):
        np.testing.assert_array_equal(a, b)
    drift.drop_before(float(t[100]))
    times, e, var = drift.smoothed()
    np.testing.assert_array_equal(times, t[100:])
    for axis in range(3):
        # the backward pass down to the rows kept is the full one's
        ex, ev = _textbook(t, d[:, axis], r[:, axis], q_v[:, axis], q_a, var_c[:, axis], tau)
        np.testing.assert_allclose(e[:, axis], ex[100:], rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(var[:, axis], ev[100:], rtol=1e-9, atol=1e-18)


def test_the_scan_composes_every_prefix():
    """_affine_scan against the maps composed one by one, for lengths that split oddly and evenly."""
    rng = np.random.default_rng(5)
    for n in (1, 2, 3, 4, 5, 7, 8, 33, 100):
        A, b, B = rng.normal(size=(n, 2, 3, 3)) * 0.5, rng.normal(size=(n, 2, 3)), rng.normal(size=(n, 2, 3, 3))
        comp = [tuple(a[..., i, j] for i in range(3) for j in range(3)) for a in (A, B)]
        sA, sb, sB = _affine_scan(comp[0], tuple(b[..., i] for i in range(3)), comp[1])
        acc_A, acc_b, acc_B = np.broadcast_to(np.eye(3), (2, 3, 3)), np.zeros((2, 3)), np.zeros((2, 3, 3))
        for j in range(n):  # g_j ∘ (the prefix before it)
            acc_A, acc_b = A[j] @ acc_A, np.einsum("aij,aj->ai", A[j], acc_b) + b[j]
            acc_B = A[j] @ acc_B @ np.swapaxes(A[j], -1, -2) + B[j]
            np.testing.assert_allclose(np.stack(sA, -1).reshape(n, 2, 3, 3)[j], acc_A, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(np.stack(sb, -1)[j], acc_b, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(np.stack(sB, -1).reshape(n, 2, 3, 3)[j], acc_B, rtol=1e-12, atol=1e-12)


def test_the_inverses_hold_from_well_to_ill_conditioned_covariances():
    """_inverse against LAPACK on symmetric positive-definite matrices in mixed units (m/s, m/s², the Δv
    error), from condition number 10 to 1e12 (the ill-conditioned ones go through LAPACK itself)."""
    rng = np.random.default_rng(11)
    for condition in (1e1, 1e4, 1e6, 1e8, 1e10, 1e12):
        q, _ = np.linalg.qr(rng.normal(size=(500, 3, 3)))
        eig = np.stack([np.ones(500), np.sqrt(condition) * np.ones(500), condition * np.ones(500)], axis=-1)
        units = np.diag([1e-3, 1e-5, 2e-3])
        m = units @ (q * eig[:, None, :]) @ np.swapaxes(q, -1, -2) @ units
        m = 0.5 * (m + np.swapaxes(m, -1, -2))
        got = np.stack(_inverse(tuple(m[:, i, j] for i in range(3) for j in range(3))), axis=-1).reshape(-1, 3, 3)
        want = np.linalg.inv(m)
        scale = np.linalg.norm(want, axis=(1, 2))[:, None, None]
        assert np.max(np.abs(got - want) / scale) < max(1e-9, condition * 1e-15), condition


@settings(max_examples=200, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(1, 3), st.integers(1, 60)),
              elements=st.floats(-1e6, 1e6, allow_nan=False) | st.sampled_from([0.0, -0.0, 1.0, -1.0])))
def test_the_fit_s_median_is_numpy_s_to_the_last_bit(x):
    """structure_fit's median of |differences| (one partition per row) against np.median, odd and even
    lengths, ties and signed zeros included; a row with a NaN keeps np.median's rule."""
    np.testing.assert_array_equal(_median_abs(x.copy()), np.median(np.abs(x), axis=1), strict=True)
    x = x.copy()
    x[0, -1] = np.nan
    np.testing.assert_array_equal(_median_abs(x.copy()), np.median(np.abs(x), axis=1))
