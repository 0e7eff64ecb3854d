"""LQR against closed-form results and independent numerical checks."""
import numpy as np
import pytest
import scipy.integrate as si
import scipy.linalg as la

from modelgen.design import lqr

A2 = np.array([[0.0, 1.0], [0.0, 0.0]])  # double integrator
B2 = np.array([[0.0], [1.0]])


def test_double_integrator_closed_form():
    # Q = I, R = 1: K = [1, sqrt(3)], P = [[sqrt(3), 1], [1, sqrt(3)]]
    K, S, E = lqr.lqr(A2, B2, np.eye(2), np.eye(1))
    np.testing.assert_allclose(K, [[1.0, np.sqrt(3.0)]], rtol=1e-12)
    np.testing.assert_allclose(S, [[np.sqrt(3.0), 1.0], [1.0, np.sqrt(3.0)]], rtol=1e-12)
    np.testing.assert_allclose(sorted(E, key=lambda z: z.imag),
                               [(-np.sqrt(3) - 1j) / 2, (-np.sqrt(3) + 1j) / 2], rtol=1e-12)


def test_care_residual_and_cost_equals_xPx(rng):
    A = rng.normal(size=(4, 4))
    B = rng.normal(size=(4, 2))
    Q, R = np.diag([1.0, 2.0, 0.5, 1.0]), np.diag([0.3, 2.0])
    K, P, E = lqr.lqr(A, B, Q, R)
    res = A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T @ P) + Q
    assert np.abs(res).max() < 1e-9 * np.abs(P).max()
    np.testing.assert_allclose(K, np.linalg.solve(R, B.T @ P), rtol=1e-12)
    assert np.all(E.real < 0)
    # the optimal cost from x0 is x0' P x0: integrate the closed loop and its cost
    x0 = rng.normal(size=4)
    Acl = A - B @ K

    def f(t, z):
        x = z[:4]
        u = -K @ x
        return np.concatenate([Acl @ x, [x @ Q @ x + u @ R @ u]])
    sol = si.solve_ivp(f, (0, 60), np.concatenate([x0, [0.0]]), rtol=1e-11, atol=1e-12)
    assert sol.y[4, -1] == pytest.approx(x0 @ P @ x0, rel=1e-6)


def test_zoh_discretization_of_double_integrator():
    dt = 0.01
    Ad, Bd = lqr.c2d(A2, B2, dt)
    np.testing.assert_allclose(Ad, [[1, dt], [0, 1]], atol=1e-15)
    np.testing.assert_allclose(Bd, [[dt**2 / 2], [dt]], atol=1e-15)


def test_sampled_cost_matches_quadrature(rng):
    A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 1))
    Q, R, dt = np.diag([1.0, 2.0, 3.0]), np.array([[0.5]]), 0.05
    Ad, Bd, Qd, Rd, Nd = lqr.c2d_lqr(A, B, Q, R, dt)
    n = 3
    F = np.block([[A, B], [np.zeros((1, 4))]])
    W = la.block_diag(Q, R)
    Wd = si.quad_vec(lambda t: la.expm(F.T * t) @ W @ la.expm(F * t), 0, dt, epsabs=1e-14)[0]
    np.testing.assert_allclose(Qd, Wd[:n, :n], rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(Nd, Wd[:n, n:], rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(Rd, Wd[n:, n:], rtol=1e-9)
    np.testing.assert_allclose(Ad, la.expm(A * dt), rtol=1e-12)


def test_discrete_gains_converge_to_continuous_as_dt_shrinks():
    A = np.array([[0.0, 1.0], [4.0, 0.0]])  # unstable
    B = np.array([[0.0], [1.0]])
    Q, R = np.diag([10.0, 1.0]), np.array([[0.1]])
    K, _, _ = lqr.lqr(A, B, Q, R)
    errs = []
    for dt in (1e-2, 1e-3, 1e-4):
        Kd, Pd, Ed = lqr.dlqr(*lqr.c2d_lqr(A, B, Q, R, dt))
        assert np.all(np.abs(Ed) < 1)
        errs.append(np.abs(Kd - K).max())
    assert errs[0] > errs[1] > errs[2] and errs[2] < 1e-3 * np.abs(K).max()


def test_dare_residual(rng):
    A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 2))
    Q, R = np.eye(3), np.eye(2)
    K, P, E = lqr.dlqr(A, B, Q, R)
    res = A.T @ P @ A - P - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A) + Q
    assert np.abs(res).max() < 1e-9 * np.abs(P).max()
    assert np.all(np.abs(E) < 1)


def test_controllability_checks():
    assert lqr.kalman_rank(A2, B2) == 2 and lqr.is_controllable(A2, B2)
    # two decoupled integrators, one unactuated: uncontrollable mode at 0 (not stabilizable)
    A = np.zeros((2, 2))
    B = np.array([[1.0], [0.0]])
    assert lqr.kalman_rank(A, B) == 1
    assert lqr.pbh_uncontrollable_modes(A, B) == [0j] or lqr.pbh_uncontrollable_modes(A, B) == [0j, 0j]
    with pytest.raises(lqr.DesignError, match="not stabilizable"):
        lqr.lqr(A, B, np.eye(2), np.eye(1))
    # an uncontrollable but stable mode is stabilizable
    A = np.diag([1.0, -2.0])
    assert not lqr.is_controllable(A, B) and lqr.is_stabilizable(A, B)
    # Q blind to the unstable mode: not detectable
    with pytest.raises(lqr.DesignError, match="not detectable"):
        lqr.lqr(A, np.array([[1.0], [1.0]]), np.diag([0.0, 1.0]), np.eye(1))


def test_kalman_rank_ignores_input_scaling():
    # F in tens of N and tau a few N m: scaling a column must not change the rank
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    for s in (1e-6, 1.0, 1e6):
        assert lqr.kalman_rank(A, B2 * s) == 2


def test_cap_derivative_gains():
    K = np.array([[100.0, -3.0, 50.0, -20.0], [1.0, 2.0, -5.0, 30.0]])
    Kc = lqr.cap_derivative_gains(K, 2, 10.0)
    np.testing.assert_array_equal(Kc[:, :2], K[:, :2])
    np.testing.assert_array_equal(Kc[:, 2:], [[10.0, -10.0], [-5.0, 10.0]])
    # only the rates of the named coordinates (the paper's gamma', phi'): coordinate 1 here
    Kc = lqr.cap_derivative_gains(K, 2, 10.0, coordinates=(1,))
    np.testing.assert_array_equal(Kc[:, :3], K[:, :3])
    np.testing.assert_array_equal(Kc[:, 3], [-10.0, 10.0])


def test_minitaur_cap_leaves_the_leg_length_rate_gain():
    import json

    from modelgen import ROOT
    rg = json.loads((ROOT / "generated" / "report.json").read_text())["reduced_gains"]
    K, Kc = json.loads((ROOT / "generated" / "report.json").read_text())["K_discrete"], rg["K_discrete"]
    assert rg["capped_rates"] == ["gamma_dot", "phi_dot"]
    assert Kc[0][3] == K[0][3] > 10 and abs(Kc[1][4]) <= 10 and abs(Kc[1][5]) <= 10
