"""Kalman algebra against independent truths: textbook forms, scipy's Riccati solver, batch least squares."""

import numpy as np
import pytest
from scipy.stats import chi2

from fusion.filters.kalman import LinearRecursion, nis, predict, steady_state, update
from fusion.filters.smoother import SteadySmoother, rts_smoother


def _system():
    """A 4-state, 2-measurement stable system (position/velocity pairs, coupled)."""
    dt = 0.1
    Phi = np.eye(4)
    Phi[0, 1] = Phi[2, 3] = dt
    Phi[1, 3] = 0.02
    Phi *= 0.999
    Q = np.diag([1e-5, 4e-3, 1e-5, 2e-3])
    H = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.3]])
    R = np.diag([0.04, 0.09])
    return Phi, Q, H, R


def test_joseph_update_equals_the_standard_form_with_the_optimal_gain():
    rng = np.random.default_rng(1)
    Phi, Q, H, R = _system()
    A = rng.normal(size=(4, 4))
    P = A @ A.T + np.eye(4)
    x = rng.normal(size=4)
    y = rng.normal(size=2)
    upd = update(x, P, y, H, R)
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    np.testing.assert_allclose(upd.K, K, rtol=1e-12)
    np.testing.assert_allclose(upd.P, (np.eye(4) - K @ H) @ P, atol=1e-12)
    np.testing.assert_allclose(upd.x, x + K @ (y - H @ x), atol=1e-12)
    assert upd.nis == pytest.approx(float((y - H @ x) @ np.linalg.solve(S, y - H @ x)))
    x_pred, P_pred = predict(x, P, Phi, Q, b=np.ones(4))
    np.testing.assert_allclose(x_pred, Phi @ x + 1.0)
    np.testing.assert_allclose(P_pred, Phi @ P @ Phi.T + Q, atol=1e-12)


def test_steady_state_gain_matches_the_iterated_filter_and_solves_the_riccati_equation():
    Phi, Q, H, R = _system()
    ss = steady_state(Phi, Q, H, R)
    P = np.eye(4) * 10.0
    for _ in range(5000):  # iterate predict/update (independent of scipy's DARE solver)
        _, P_pred = predict(np.zeros(4), P, Phi, Q)
        upd = update(np.zeros(4), P_pred, np.zeros(2), H, R)
        P = upd.P
    np.testing.assert_allclose(ss.K, upd.K, rtol=1e-8)
    np.testing.assert_allclose(ss.P_pred, P_pred, rtol=1e-8)
    X = ss.P_pred
    residual = Phi @ X @ Phi.T - Phi @ X @ H.T @ np.linalg.solve(H @ X @ H.T + R, H @ X @ Phi.T) + Q - X
    assert np.max(np.abs(residual)) < 1e-12 * np.max(np.abs(X))
    assert np.max(np.abs(np.linalg.eigvals(ss.A))) < 1.0


@pytest.mark.parametrize("kind", ["random", "jordan", "filter"])
def test_linear_recursion_equals_the_plain_loop(kind):
    rng = np.random.default_rng(7)
    if kind == "random":
        A = rng.normal(size=(6, 6)) * 0.3
    elif kind == "jordan":  # defective: the eigenbasis path must step aside
        A = np.array([[0.9, 1.0, 0.0], [0.0, 0.9, 1.0], [0.0, 0.0, 0.9]])
    else:
        A = steady_state(*_system()).A
    n = len(A)
    c = rng.normal(size=(20000, n))
    x0 = rng.normal(size=n)
    rec = LinearRecursion(A)
    got = rec.run(c, x0, block=4096)
    x, ref = x0, np.empty_like(c)
    for k in range(len(c)):
        x = A @ x + c[k]
        ref[k] = x
    np.testing.assert_allclose(got, ref, atol=1e-8 * max(1.0, np.abs(ref).max()))
    if kind == "jordan":
        assert not rec.eigen
    if kind == "random":  # real modes and a complex pair, both in their mode coordinates
        assert rec.eigen and len(rec.lam_real) == 4 and len(rec.lam_pair) == 1


def test_rts_smoother_equals_the_batch_least_squares_solution():
    """For a linear-Gaussian model the RTS smoother is the MAP of all states given all data:
    solve the stacked normal equations directly and compare means and covariances."""
    rng = np.random.default_rng(11)
    Phi, Q, H, R = _system()
    N, n, m = 60, 4, 2
    P0 = np.eye(n) * 0.5
    x = rng.multivariate_normal(np.zeros(n), P0)
    ys = []
    for _ in range(N):
        ys.append(H @ x + rng.multivariate_normal(np.zeros(m), R))
        x = Phi @ x + rng.multivariate_normal(np.zeros(n), Q)
    # Forward filter (prior at k = 0 is N(0, P0)).
    x_f, P_f, x_p, P_p = np.zeros((N, n)), np.zeros((N, n, n)), np.zeros((N, n)), np.zeros((N, n, n))
    xk, Pk = np.zeros(n), P0
    for k in range(N):
        if k:
            xk, Pk = predict(xk, Pk, Phi, Q)
        x_p[k], P_p[k] = xk, Pk
        upd = update(xk, Pk, ys[k], H, R)
        xk, Pk = upd.x, upd.P
        x_f[k], P_f[k] = xk, Pk
    x_s, P_s = rts_smoother(x_f, P_f, x_p, P_p, Phi)
    # Batch: information matrix of the prior, the dynamics and the measurements.
    Qi, Ri = np.linalg.inv(Q), np.linalg.inv(R)
    info = np.zeros((N * n, N * n))
    rhs = np.zeros(N * n)
    info[:n, :n] += np.linalg.inv(P0)
    for k in range(N):
        s = slice(k * n, (k + 1) * n)
        info[s, s] += H.T @ Ri @ H
        rhs[s] += H.T @ Ri @ ys[k]
        if k + 1 < N:
            t = slice((k + 1) * n, (k + 2) * n)
            info[s, s] += Phi.T @ Qi @ Phi
            info[t, t] += Qi
            info[s, t] -= Phi.T @ Qi
            info[t, s] -= Qi @ Phi
    cov = np.linalg.inv(info)
    mean = cov @ rhs
    np.testing.assert_allclose(x_s.ravel(), mean, atol=1e-9)
    for k in range(N):
        np.testing.assert_allclose(P_s[k], cov[k * n:(k + 1) * n, k * n:(k + 1) * n], atol=1e-10)


def test_steady_smoother_matches_the_time_varying_smoother_away_from_the_ends():
    Phi, Q, H, R = _system()
    ss = steady_state(Phi, Q, H, R)
    sm = SteadySmoother(ss, Phi)
    rng = np.random.default_rng(5)
    N = 3000
    x_f = rng.normal(size=(N, 4))
    x_p = rng.normal(size=(N, 4))
    P_f = np.broadcast_to(ss.P_post, (N, 4, 4)).copy()
    P_p = np.broadcast_to(ss.P_pred, (N, 4, 4)).copy()
    x_ref, P_ref = rts_smoother(x_f, P_f, x_p, P_p, Phi)
    x_fast = sm.backward(x_f[:-1], x_p[1:], x_ref[-1])
    np.testing.assert_allclose(x_fast, x_ref[:-1], atol=1e-9)
    np.testing.assert_allclose(P_ref[N // 2], sm.P_smooth, rtol=1e-9, atol=1e-15)


def test_nis_and_nees_of_a_consistent_filter_are_chi_square():
    """Simulate the model itself; NIS (m = 2) and NEES (n = 4) must average their degrees of freedom
    within the 95 % bounds of the average of N independent χ² draws (steady state, 4000 runs of one step)."""
    Phi, Q, H, R = _system()
    ss = steady_state(Phi, Q, H, R)
    rng = np.random.default_rng(21)
    runs = 4000
    err_post = rng.multivariate_normal(np.zeros(4), ss.P_post, size=runs)  # x − x̂ after an update
    err_pred = err_post @ Phi.T + rng.multivariate_normal(np.zeros(4), Q, size=runs)
    v = rng.multivariate_normal(np.zeros(2), R, size=runs)
    nu = err_pred @ H.T + v
    err_new = err_pred - nu @ ss.K.T
    nis_mean = nis(nu, np.linalg.inv(ss.S)).mean()
    nees_mean = nis(err_new, np.linalg.inv(ss.P_post)).mean()
    for value, dof in ((nis_mean, 2), (nees_mean, 4)):
        lo, hi = chi2.ppf([0.025, 0.975], dof * runs) / runs
        assert lo < value < hi
