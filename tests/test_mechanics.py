"""Euler-Lagrange derivation against the paper and against textbook acrobot equations."""
import numpy as np
import pytest
import sympy as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from modelgen.symbolic import paper
from modelgen.symbolic.mechanics import derive
from modelgen.symbolic.model import Model, Parameter, dot
from modelgen.symbolic.models import acrobot, lemma_acrobot, minitaur
from modelgen.symbolic.reduction import pullback


def test_minitaur_equations_equal_paper_eq_14_to_16():
    eom = derive(minitaur.MODEL)
    for i, (lhs, rhs) in enumerate(paper.EQUATIONS_OF_MOTION):
        assert sp.simplify(eom.residual[i] - (lhs - rhs)) == 0, f"eq. {14 + i}"


def test_generalized_forces_from_input_power():
    # eq. 13: Q = dP/dq' with P = tau (gamma' - phi') + F l'
    assert list(derive(minitaur.MODEL).Q) == [minitaur.F, minitaur.tau, -minitaur.tau]


def test_mass_matrix_symmetric():
    for model in (minitaur.MODEL, acrobot.MODEL, lemma_acrobot.MODEL):
        M = derive(model).M
        assert M == M.T


_M_num = sp.lambdify((minitaur.l, minitaur.gamma, minitaur.phi, minitaur.m, minitaur.I_b, minitaur.L),
                     derive(minitaur.MODEL).M, "numpy")


@settings(max_examples=300, deadline=None)
@given(l=st.floats(0.1, 0.3), gamma=st.floats(-np.pi, np.pi), phi=st.floats(-np.pi, np.pi),
       m=st.floats(0.5, 20), I_b=st.floats(0.01, 1.0), L=st.floats(0.1, 1.0))
def test_minitaur_mass_matrix_positive_definite(l, gamma, phi, m, I_b, L):
    M = np.array(_M_num(l, gamma, phi, m, I_b, L), dtype=float)
    assert np.linalg.eigvalsh(M).min() > 0


def test_acrobot_equals_spong_textbook_form():
    # Spong / Drake: M q'' + C q' = tau_g + B u, with damping b q' on the left.
    a = acrobot
    c2, s1, s2, s12 = sp.cos(a.theta2), sp.sin(a.theta1), sp.sin(a.theta2), sp.sin(a.theta1 + a.theta2)
    qd1, qd2 = dot(a.theta1), dot(a.theta2)
    M_ref = sp.Matrix([
        [a.I1 + a.I2 + a.m1 * a.lc1**2 + a.m2 * (a.l1**2 + a.lc2**2 + 2 * a.l1 * a.lc2 * c2),
         a.I2 + a.m2 * (a.lc2**2 + a.l1 * a.lc2 * c2)],
        [a.I2 + a.m2 * (a.lc2**2 + a.l1 * a.lc2 * c2), a.I2 + a.m2 * a.lc2**2]])
    C = sp.Matrix([[-2 * a.m2 * a.l1 * a.lc2 * s2 * qd2, -a.m2 * a.l1 * a.lc2 * s2 * qd2],
                   [a.m2 * a.l1 * a.lc2 * s2 * qd1, 0]])
    tau_g = sp.Matrix([-a.m1 * a.g * a.lc1 * s1 - a.m2 * a.g * (a.l1 * s1 + a.lc2 * s12),
                       -a.m2 * a.g * a.lc2 * s12])
    h_ref = C * sp.Matrix([qd1, qd2]) - tau_g + sp.Matrix([a.b1 * qd1, a.b2 * qd2])
    eom = derive(a.MODEL)
    assert (eom.M - M_ref).applyfunc(sp.simplify) == sp.zeros(2, 2)
    assert (eom.h - h_ref).applyfunc(sp.simplify) == sp.zeros(2, 1)
    assert list(eom.Q) == [0, a.tau]


def test_lemma_acrobot_is_special_case_of_general_acrobot():
    """theta1 = pi + gamma, theta2 = phi - gamma - pi/2; m1 = I1 = 0, l1 = r, lc2 = L/2,
    m2 = m, I2 = I_b, no damping; the elbow torque is -tau (power tau2 theta2' = -tau (phi' - gamma'))."""
    a, la = acrobot, lemma_acrobot
    params = {a.m1: 0, a.I1: 0, a.l1: la.r, a.lc2: la.L / 2, a.m2: la.m, a.I2: la.I_b,
              a.b1: 0, a.b2: 0, a.g: la.g, a.tau: -la.tau}
    mapping = {a.theta1: sp.pi + la.gamma, a.theta2: la.phi - la.gamma - sp.pi / 2}
    pulled = pullback(derive(a.MODEL), mapping, la.MODEL.coordinates).subs(params)
    target = derive(la.MODEL).residual
    assert (pulled - target).applyfunc(sp.simplify) == sp.zeros(2, 1)


def test_dissipation_enters_with_its_gradient():
    x, b, k, u = sp.Symbol("x", real=True), sp.Symbol("b", positive=True), sp.Symbol("k", positive=True), \
        sp.Symbol("u", real=True)
    model = Model(name="damped", coordinates=(x,), parameters=(Parameter(b, "N s/m", "d"), Parameter(k, "N/m", "k")),
                  inputs=(u,), kinetic=dot(x) ** 2 / 2, potential=k * x**2 / 2, power=u * dot(x),
                  dissipation=b * dot(x) ** 2 / 2)
    eom = derive(model)
    assert sp.expand(eom.residual[0] - (sp.Symbol("x_ddot", real=True) + b * dot(x) + k * x - u)) == 0


def test_model_rejects_undeclared_symbols():
    import pytest
    x, c = sp.Symbol("x", real=True), sp.Symbol("c")
    with pytest.raises(ValueError, match="undeclared symbols c"):
        Model(name="bad", coordinates=(x,), parameters=(), inputs=(sp.Symbol("u", real=True),), kinetic=dot(x) ** 2,
              potential=c * x, power=sp.Integer(0))


def _euler_lagrange_by_time_functions(model):
    """Independent reference: q(t) as sympy functions of time, d/dt dL/dq' - dL/dq + dD/dq' - dP/dq'
    by sympy's own chain rule, back in plain symbols."""
    t = sp.Symbol("t")
    qf = [sp.Function(q.name)(t) for q in model.coordinates]
    to_t = {**{q: f for q, f in zip(model.coordinates, qf)},
            **{v: f.diff(t) for v, f in zip(model.velocities, qf)}}
    back = {**{f.diff(t, 2): a for f, a in zip(qf, model.accelerations)},
            **{f.diff(t): v for f, v in zip(qf, model.velocities)}}
    back2 = {f: q for f, q in zip(qf, model.coordinates)}
    Lag = (model.kinetic - model.potential).subs(to_t)
    D, P = model.dissipation.subs(to_t), model.power.subs(to_t)
    rows = []
    for f in qf:
        fd = f.diff(t)
        e = Lag.diff(fd).diff(t) - Lag.diff(f) + D.diff(fd) - P.diff(fd)
        rows.append(e.subs(back).subs(back2))
    return sp.Matrix(rows)


@pytest.mark.slow
def test_derivation_equals_time_function_euler_lagrange():
    from modelgen.symbolic.models import get
    x, y, theta = (sp.Symbol(s, real=True) for s in ("x", "y", "theta"))
    Bz, m, k = (sp.Symbol(s, positive=True) for s in ("B_z", "m", "k"))
    ux = sp.Symbol("u_x", real=True)
    # a charge in a magnetic field: T has terms linear in the velocities (gyroscopic), and a
    # coordinate-dependent inertia term, so every branch of the monomial bookkeeping is used
    magnetic = Model(name="magnetic", coordinates=(x, y, theta),
                     parameters=(Parameter(Bz, "T", "field"), Parameter(m, "kg", "mass"), Parameter(k, "N/m", "k")),
                     inputs=(ux,), kinetic=m / 2 * (dot(x) ** 2 + dot(y) ** 2) + Bz / 2 * (x * dot(y) - y * dot(x))
                     + m * x ** 2 * sp.cos(theta) ** 2 * dot(theta) ** 2 / 2 + m * sp.sin(y) * dot(x) * dot(theta),
                     potential=k * (x ** 2 + y ** 2) / 2, power=ux * dot(x), dissipation=k * dot(theta) ** 2 / 2)
    for model in (minitaur.MODEL, acrobot.MODEL, get("cart_pendulum_3"), magnetic):
        ref = _euler_lagrange_by_time_functions(model)
        assert (derive(model).residual - ref).applyfunc(sp.expand).applyfunc(sp.simplify) == sp.zeros(*ref.shape), \
            model.name
