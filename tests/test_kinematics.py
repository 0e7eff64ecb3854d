"""5-bar leg kinematics (paper eq. 1-6): conventions, round trips, power, inverse torques."""
import numpy as np
import pytest
import sympy as sp

from modelgen.symbolic import paper
from modelgen.symbolic.kinematics import FiveBarLeg, KinematicsError

leg = FiveBarLeg(paper.L1, paper.L2)
num = FiveBarLeg(0.1, 0.2)


def test_inverse_is_paper_eq_3_4_and_length_is_eq_1():
    th1, th2 = leg.inverse(paper.l, paper.gamma, paper.phi)
    assert sp.simplify(th1 - paper.MOTOR_ANGLES[0]) == 0
    assert sp.simplify(th2 - paper.MOTOR_ANGLES[1]) == 0
    l, _ = leg.forward(paper.theta1, paper.theta2, paper.phi)
    assert sp.simplify(l - paper.LEG_LENGTH) == 0


def test_forward_gamma_corrects_paper_eq_2_by_half_pi():
    # Paper eq. 2 reads gamma = pi - (theta1 + theta2)/2 + phi; with eq. 3-4 kept, the
    # consistent map is pi/2 lower (the slip flagged in paper.md).
    _, gamma = leg.forward(paper.theta1, paper.theta2, paper.phi)
    paper_eq2 = sp.pi - (paper.theta1 + paper.theta2) / 2 + paper.phi
    assert sp.simplify(paper_eq2 - gamma) == sp.pi / 2


def test_round_trips_at_many_points(rng):
    l = rng.uniform(0.1005, 0.2995, 5000)
    gamma, phi = rng.uniform(-1.5, 1.5, 5000), rng.uniform(0, np.pi, 5000)
    th1, th2 = num.inverse_numeric(l, gamma, phi)
    l2, g2 = num.forward_numeric(th1, th2, phi)
    np.testing.assert_allclose(l2, l, rtol=0, atol=1e-12)
    np.testing.assert_allclose(g2, gamma, rtol=0, atol=1e-12)
    half = rng.uniform(0.01, np.pi - 0.01, 5000)
    mean = rng.uniform(-3, 3, 5000)
    l3, g3 = num.forward_numeric(mean - half, mean + half, phi)
    t1, t2 = num.inverse_numeric(l3, g3, phi)
    np.testing.assert_allclose(t1, mean - half, rtol=0, atol=1e-12)
    np.testing.assert_allclose(t2, mean + half, rtol=0, atol=1e-12)


def test_upright_stance_points_leg_down_the_body_axis():
    th1, th2 = num.inverse_numeric(0.2, 0.0, np.pi / 2)
    assert (th1 + th2) / 2 == pytest.approx(np.pi)
    # law of cosines: L2^2 = L1^2 + l^2 - 2 L1 l cos(half)
    half = (th2 - th1) / 2
    assert 0.2**2 == pytest.approx(0.1**2 + 0.2**2 - 2 * 0.1 * 0.2 * np.cos(half))


def test_virtual_power_equals_minus_motor_power():
    """Eq. 5-6 with the paper's signs: F l' + tau beta' = -(tau1 theta1' + tau2 theta2')."""
    l, beta = sp.symbols("l beta", positive=True)
    l_dot, beta_dot, tau1, tau2 = sp.symbols("l_dot beta_dot tau1 tau2", real=True)
    th1, th2 = leg.inverse(l, beta, 0)
    th1_dot = sp.diff(th1, l) * l_dot + sp.diff(th1, beta) * beta_dot
    th2_dot = sp.diff(th2, l) * l_dot + sp.diff(th2, beta) * beta_dot
    F, tau = leg.virtual_inputs(tau1, tau2, l)
    assert sp.simplify(F * l_dot + tau * beta_dot + tau1 * th1_dot + tau2 * th2_dot) == 0


def test_motor_torques_invert_virtual_inputs(rng):
    l = rng.uniform(0.102, 0.298, 1000)
    F, tau = rng.normal(50, 30, 1000), rng.normal(0, 5, 1000)
    t1, t2 = num.motor_torques_numeric(F, tau, l)
    F2, tau2 = num.virtual_inputs_numeric(t1, t2, l)
    np.testing.assert_allclose(F2, F, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(tau2, tau, rtol=1e-12, atol=1e-12)
    # two legs in parallel share the command equally
    a1, a2 = num.motor_torques_numeric(F, tau, l, legs=2)
    np.testing.assert_allclose(num.virtual_inputs_numeric(a1, a2, l), (F / 2, tau / 2), rtol=1e-12, atol=1e-9)


def test_motor_torques_against_finite_difference_jacobian():
    """Independent of the symbolic chain: by virtual work, tau_i = -dtheta_i/dq J^-T (F, tau)."""
    l0, h = 0.17, 1e-6
    J = np.empty((2, 2))
    for col, (dl, db) in enumerate(((h, 0), (0, h))):
        p = np.array(num.inverse_numeric(l0 + dl, db, 0.0)).ravel()
        m = np.array(num.inverse_numeric(l0 - dl, -db, 0.0)).ravel()
        J[:, col] = (p - m) / (2 * h)
    F, tau = 30.0, 2.0
    expected = -np.linalg.solve(J.T, [F, tau])
    np.testing.assert_allclose(np.ravel(num.motor_torques_numeric(F, tau, l0)), expected, rtol=1e-6)


@pytest.mark.parametrize("l", [0.1, 0.05, 0.30001, 0.31, float("nan")])
def test_out_of_reach_is_a_clear_error(l):
    with pytest.raises(KinematicsError, match="outside the reach"):
        num.inverse_numeric(l, 0, 1.5)


def test_impossible_geometry_is_refused():
    with pytest.raises(KinematicsError, match="L2 > L1"):
        FiveBarLeg(0.2, 0.2).inverse_numeric(0.1, 0, 0)
    with pytest.raises(KinematicsError, match=r"\(theta2 - theta1\)/2"):
        num.forward_numeric(1.0, 0.5, 0.0)
