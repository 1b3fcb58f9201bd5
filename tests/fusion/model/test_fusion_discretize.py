"""Van Loan discretisation against direct numerical integration and a published example."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fusion.errors import FusionError
from fusion.model.discretize import input_integral, van_loan


def _direct(F, GQG, dt):
    """Φ and Q_d by integrating dΦ/dt = FΦ, dQ/dt = FQ + QFᵀ + G Q_c Gᵀ from 0 to dt (scipy)."""
    n = len(F)

    def rhs(_, y):
        Phi, Q = y[:n * n].reshape(n, n), y[n * n:].reshape(n, n)
        return np.concatenate([(F @ Phi).ravel(), (F @ Q + Q @ F.T + GQG).ravel()])

    y0 = np.concatenate([np.eye(n).ravel(), np.zeros(n * n)])
    sol = solve_ivp(rhs, (0.0, dt), y0, rtol=1e-12, atol=1e-14)
    y = sol.y[:, -1]
    return y[:n * n].reshape(n, n), y[n * n:].reshape(n, n)


def test_van_loan_equals_direct_integration_on_a_coupled_system():
    rng = np.random.default_rng(3)
    F = rng.normal(size=(5, 5)) * 0.7 - 0.5 * np.eye(5)
    G = rng.normal(size=(5, 3))
    Qc = np.diag([0.3, 1.2, 0.05])
    Phi, Qd = van_loan(F, G, Qc, 0.4)
    Phi_ref, Q_ref = _direct(F, G @ Qc @ G.T, 0.4)
    np.testing.assert_allclose(Phi, Phi_ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(Qd, Q_ref, rtol=0, atol=1e-10)
    assert np.allclose(Qd, Qd.T) and np.all(np.linalg.eigvalsh(Qd) > 0.0)


def test_van_loan_on_the_fusion_model_matches_integration():
    """The full model's own frozen F and Q_c over one GX3 step."""
    from fusion.filters.full import FullModel
    from fusion.model.inputs import Geometry
    from fusion.model.noise import ImuNoise

    lin = FullModel(Geometry.from_config(), ImuNoise.from_config(), 0.01).linear
    Phi, Qd = van_loan(lin.F, np.eye(lin.n), lin.Qc, 0.01)
    Phi_ref, Q_ref = _direct(lin.F, lin.Qc, 0.01)
    np.testing.assert_allclose(Phi, Phi_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Qd, Q_ref, rtol=1e-8, atol=1e-20)


def test_van_loan_reproduces_the_published_oscillator_example():
    # Brown & Hwang (2012, pp. 126–7), as in filterpy's docstring: F = [[0, 1], [-1, 0]], G = [0, 2]ᵀ, Δt = 0.1.
    Phi, Qd = van_loan([[0.0, 1.0], [-1.0, 0.0]], [[0.0], [2.0]], [[1.0]], 0.1)
    np.testing.assert_allclose(Phi, [[0.99500, 0.09983], [-0.09983, 0.99500]], atol=5e-6)
    np.testing.assert_allclose(Qd, [[0.00133, 0.01993], [0.01993, 0.39867]], atol=5e-6)


def test_random_walk_closed_form():
    # Position/velocity with white acceleration q: Q = q [[dt³/3, dt²/2], [dt²/2, dt]].
    q, dt = 0.7, 0.25
    _, Qd = van_loan([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], [[q]], dt)
    np.testing.assert_allclose(Qd, q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]), rtol=1e-12)


def test_input_integral_closed_forms():
    a, dt = -0.8, 0.3
    assert input_integral([[a]], dt)[0, 0] == pytest.approx((np.exp(a * dt) - 1.0) / a, rel=1e-12)
    # Nilpotent: ∫ e^{Fσ} dσ = dt I + dt²/2 F.
    F = np.array([[0.0, 2.0], [0.0, 0.0]])
    np.testing.assert_allclose(input_integral(F, dt), dt * np.eye(2) + dt**2 / 2 * F, rtol=1e-12)


@pytest.mark.parametrize("F, G, Qc, dt, match", [
    ([[0.0, 1.0]], [[1.0]], [[1.0]], 0.1, "square"),
    ([[0.0]], [[1.0, 0.0]], [[1.0]], 0.1, "G must have shape"),
    ([[0.0]], [[1.0]], [[1.0]], 0.0, "positive"),
    ([[np.nan]], [[1.0]], [[1.0]], 0.1, "finite"),
])
def test_bad_arguments_are_refused(F, G, Qc, dt, match):
    with pytest.raises(FusionError, match=match):
        van_loan(F, G, Qc, dt)
