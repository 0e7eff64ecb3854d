"""Time-varying LQR (issue 24's building block) against scipy's DARE, the cost it claims and
CasADi's derivatives against finite differences."""
import numpy as np
import pytest

from modelgen.config import builtin
from modelgen.design.controller import design_controller
from modelgen.design.lqr import DesignError, c2d_lqr, dlqr
from modelgen.design.tvlqr import linearize_along, tvlqr
from modelgen.symbolic import models


@pytest.fixture(scope="module")
def minitaur_lqr():
    model, cfg = models.get("minitaur"), builtin("minitaur")
    d = design_controller(model, cfg).lqr
    return c2d_lqr(d.A, d.B, d.Q, d.R, d.dt)


def test_on_the_equilibrium_it_is_the_upright_lqr(minitaur_lqr):
    """A constant trajectory at the equilibrium with the DARE's S at its end: every tick's gain
    is the discrete LQR's (scipy's DARE), and S stays the DARE's (measured to 6e-13 of the
    entries' scale; allowed 1e-10; without the sampled cost's cross term N they differ by 2e-3)."""
    Ad, Bd, Qd, Rd, Nd = minitaur_lqr
    K, S, _ = dlqr(Ad, Bd, Qd, Rd, Nd)
    steps = 50
    tv = tvlqr(np.repeat(Ad[None], steps, 0), np.repeat(Bd[None], steps, 0), Qd, Rd, S, Nd)
    for k in (0, steps // 2, steps - 1):
        np.testing.assert_allclose(tv.K[k], K, rtol=0, atol=1e-10 * np.abs(K).max())
        np.testing.assert_allclose(tv.S[k], S, rtol=0, atol=1e-10 * np.abs(S).max())


def test_from_a_zero_terminal_cost_it_converges_to_the_lqr(minitaur_lqr):
    """S_N = 0: far from the end the recursion reaches the DARE's fixed point (5 s of 1 kHz ticks:
    the slowest closed-loop mode of the sampled LQR, |z| = 0.9955, decays to 1e-10 over it; K_0
    measured within 4e-13 of the LQR's scale, allowed 1e-10)."""
    Ad, Bd, Qd, Rd, Nd = minitaur_lqr
    K, _, E = dlqr(Ad, Bd, Qd, Rd, Nd)
    steps = 5000
    assert np.max(np.abs(E)) ** steps < 1e-8
    tv = tvlqr(np.repeat(Ad[None], steps, 0), np.repeat(Bd[None], steps, 0), Qd, Rd, np.zeros_like(Ad), Nd)
    np.testing.assert_allclose(tv.K[0], K, rtol=0, atol=1e-10 * np.abs(K).max())
    assert not np.allclose(tv.K[-1], K, rtol=1e-2)   # near the end it is not the LQR


def test_the_cost_to_go_is_what_the_law_costs_and_is_the_least(rng):
    """A random time-varying system: running the law from x0 costs exactly x0' S_0 x0 (the sum
    computed here, independently of the recursion), and any perturbed gain sequence costs more."""
    n, m, steps = 4, 2, 30
    A = np.eye(n) + 0.3 * rng.normal(size=(steps, n, n))
    B = rng.normal(size=(steps, n, m))
    Q, R = np.diag([1.0, 2.0, 0.5, 1.0]), np.diag([0.3, 2.0])
    Nx = 0.1 * rng.normal(size=(n, m))
    SN = np.eye(n) * 3.0
    tv = tvlqr(A, B, Q, R, SN, Nx)

    def cost(K, x0):
        x, J = x0.copy(), 0.0
        for k in range(steps):
            u = -K[k] @ x
            J += x @ Q @ x + 2 * x @ Nx @ u + u @ R @ u
            x = A[k] @ x + B[k] @ u
        return J + x @ SN @ x

    for _ in range(3):
        x0 = rng.normal(size=n)
        J = cost(tv.K, x0)
        assert J == pytest.approx(x0 @ tv.S[0] @ x0, rel=1e-10)
        for _ in range(3):
            assert cost(tv.K + 1e-3 * rng.normal(size=tv.K.shape), x0) > J


def test_an_indefinite_stage_is_refused():
    A, B = np.eye(2)[None], np.array([[[0.0], [1.0]]])
    with pytest.raises(DesignError, match="not positive definite at tick 0"):
        tvlqr(A, B, np.eye(2), -np.eye(1), np.zeros((2, 2)))
    with pytest.raises(DesignError, match="same N"):
        tvlqr(np.repeat(A, 2, 0), B, np.eye(2), np.eye(1), np.zeros((2, 2)))


def test_the_linearization_is_the_sampled_plants_derivative():
    """CasADi's exact Jacobians of the Minitaur's RK4 step (1 ms, motor torques through the
    5-bar) along a swing, against central differences (h = 1e-6: they agree to 1.6e-9 of the
    entries' scale, measured; allowed 1e-7)."""
    from modelgen.design.recovery import RecoveryProblem   # the stance model's step in motor torques

    pb = RecoveryProblem(models.get("minitaur"), builtin("minitaur"), compiled=False)
    step = pb.step_function(1e-3)
    rng = np.random.default_rng(3)
    xs = pb.x_eq + np.linspace(0, 1, 6)[:, None] * np.array([0.01, 0.2, -0.15, 0.3, -1.0, 0.8])
    us = pb.torque_eq + rng.uniform(-2, 2, size=(5, 2))
    A, B = linearize_along(step, xs, us)
    assert A.shape == (5, 6, 6) and B.shape == (5, 6, 2)
    f = lambda x_, u_: np.array(step(x_, u_)).ravel()
    d = 1e-6
    for k in range(5):
        Afd = np.array([(f(xs[k] + d * e, us[k]) - f(xs[k] - d * e, us[k])) / (2 * d) for e in np.eye(6)]).T
        Bfd = np.array([(f(xs[k], us[k] + d * e) - f(xs[k], us[k] - d * e)) / (2 * d) for e in np.eye(2)]).T
        np.testing.assert_allclose(A[k], Afd, rtol=0, atol=1e-7 * np.abs(Afd).max())
        np.testing.assert_allclose(B[k], Bfd, rtol=0, atol=1e-7 * np.abs(Bfd).max())
        assert not np.allclose(A[k], A[0]) or k == 0   # the trajectory moves: the Jacobians do
