"""Lemma 2.1 and the linearization of eq. 27-30, symbolically and against CasADi AD."""
import dataclasses

import numpy as np
import pytest
import sympy as sp

from modelgen.errors import VerificationError
from modelgen.symbolic import paper
from modelgen.symbolic.linearization import check_equilibrium, linearize
from modelgen.symbolic.mechanics import derive
from modelgen.symbolic.models import lemma_acrobot, minitaur
from modelgen.symbolic.numerics import casadi_model
from modelgen.symbolic.reduction import check_lock_reduction, lemma_2_1


def test_lemma_2_1_passes_and_F_drops_out():
    report = lemma_2_1()
    assert report.passed
    assert report.residuals == {"gamma": 0, "phi": 0}
    assert report.energy_residuals == {"T": 0, "U": 0, "P": 0}
    assert report.dropped_inputs == ("F",)
    # The locked l equation is the constraint force: paper eq. 14 with l = r, l' = l'' = 0.
    lhs, _ = paper.EQUATIONS_OF_MOTION[0]
    expected = lhs.subs({paper.l: lemma_acrobot.r, paper.l_dot: 0, paper.l_ddot: 0})
    assert sp.simplify(report.constraint.rhs - expected) == 0


def test_lemma_check_fails_for_a_wrong_target():
    wrong = dataclasses.replace(lemma_acrobot.MODEL, name="wrong", potential=2 * lemma_acrobot.MODEL.potential)
    report = check_lock_reduction(minitaur.MODEL, minitaur.l, lemma_acrobot.r, wrong, locked_input=minitaur.F)
    assert not report.passed
    assert report.residuals["gamma"] != 0 and report.energy_residuals["U"] != 0
    assert report.lines()[0].startswith("FAIL")


def test_linearization_equals_paper_eq_29_30():
    lin = linearize(minitaur.MODEL)
    A, B = paper.linearization()
    assert (lin.A - A).applyfunc(sp.simplify) == sp.zeros(6, 6)
    assert (lin.B - B).applyfunc(sp.simplify) == sp.zeros(6, 2)
    assert lin.x_eq == (minitaur.delta, 0, sp.pi / 2, 0, 0, 0)
    assert lin.u_eq == (minitaur.m * minitaur.g, 0)


def test_leg_subsystem_decouples_and_rest_is_lemma_acrobot():
    lin = linearize(minitaur.MODEL)
    leg, acro = [0, 3], [1, 2, 4, 5]
    assert lin.A.extract(leg, acro) == sp.zeros(2, 4) and lin.A.extract(acro, leg) == sp.zeros(4, 2)
    assert lin.B.extract(leg, [1]) == sp.zeros(2, 1) and lin.B.extract(acro, [0]) == sp.zeros(4, 1)
    assert lin.A.extract(leg, leg) == sp.Matrix([[0, 1], [0, 0]])  # double integrator
    la = linearize(lemma_acrobot.MODEL)
    sub = {lemma_acrobot.r: minitaur.delta}
    assert (lin.A.extract(acro, acro) - la.A.subs(sub)).applyfunc(sp.simplify) == sp.zeros(4, 4)
    assert (lin.B.extract(acro, [1]) - la.B.subs(sub)).applyfunc(sp.simplify) == sp.zeros(4, 1)


def test_non_equilibrium_is_refused_with_its_residual():
    eom = derive(minitaur.MODEL)
    point = dict(minitaur.MODEL.equilibrium)
    point[minitaur.phi] = sp.pi / 3
    with pytest.raises(VerificationError, match=r"phi equation residual"):
        check_equilibrium(eom, point)
    point = dict(minitaur.MODEL.equilibrium)
    point[minitaur.F] = 0
    with pytest.raises(VerificationError, match=r"l equation residual g\*m"):
        check_equilibrium(eom, point)


def test_casadi_jacobians_match_symbolic(minitaur_values):
    cm = casadi_model(minitaur.MODEL)
    A, B, x_eq, u_eq = linearize(minitaur.MODEL).numeric(minitaur_values)
    Ac, Bc = cm.jacobians(x_eq, u_eq, [minitaur_values[n] for n in cm.parameter_names])
    np.testing.assert_allclose(Ac, A, rtol=0, atol=1e-9)
    np.testing.assert_allclose(Bc, B, rtol=0, atol=1e-9)


def test_casadi_forward_dynamics_solve_paper_equations(minitaur_values, rng):
    """x' from CasADi satisfies the paper's eq. 14-16 at random states and inputs."""
    cm = casadi_model(minitaur.MODEL)
    p = [minitaur_values[n] for n in cm.parameter_names]
    residual = sp.lambdify(
        [paper.l, paper.gamma, paper.phi, paper.l_dot, paper.gamma_dot, paper.phi_dot,
         paper.l_ddot, paper.gamma_ddot, paper.phi_ddot, paper.F, paper.tau],
        [(lhs - rhs).subs({getattr(paper, k): v for k, v in minitaur_values.items()})
         for lhs, rhs in paper.EQUATIONS_OF_MOTION])
    for _ in range(200):
        x = np.concatenate([[rng.uniform(0.11, 0.29)], rng.uniform(-1, 1, 2) + [0, np.pi / 2], rng.normal(0, 2, 3)])
        u = rng.normal([50, 0], [20, 5])
        xdot = np.array(cm.forward_dynamics(x, u, p)).ravel()
        np.testing.assert_allclose(residual(*x, *xdot[3:], *u), 0, atol=1e-9)
