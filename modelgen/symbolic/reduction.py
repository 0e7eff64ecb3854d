"""Reductions between models: lock a coordinate, or change coordinates, and compare.

Lemma 2.1 of the paper: with l' == 0 the Minitaur model is the acrobot of eq.
22-26 with r = l(0). Locking a coordinate sets it to a constant and its velocity
and acceleration to zero; the remaining Euler-Lagrange equations are compared
with the target's, and the locked coordinate's equation is what remains: the
constraint force that keeps it locked.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import sympy as sp

from modelgen.symbolic.mechanics import EquationsOfMotion, derive, is_zero, tidy
from modelgen.symbolic.model import Model, ddot, dot, time_derivative
from modelgen.symbolic.models import lemma_acrobot, minitaur


@dataclass(frozen=True)
class ReductionReport:
    source: str
    target: str
    locked: str
    passed: bool
    residuals: dict = field(default_factory=dict)         # coordinate name -> residual of its equation
    energy_residuals: dict = field(default_factory=dict)  # "T", "U", "P" -> source minus target
    dropped_inputs: tuple = ()                            # inputs absent from the reduced equations
    constraint: sp.Expr | None = None                     # locked equation solved for its input

    def lines(self) -> list[str]:
        out = [f"{'PASS' if self.passed else 'FAIL'} {self.source} with {self.locked} locked "
               f"reduces to {self.target}"]
        for name, r in {**self.residuals, **self.energy_residuals}.items():
            if r != 0:
                out.append(f"  residual {name}: {r}")
        if self.constraint is not None:
            out.append(f"  constraint: {self.constraint}")
        return out


def _lock_subs(coordinate: sp.Symbol, value) -> dict:
    return {coordinate: value, dot(coordinate): 0, ddot(coordinate): 0}


def lock(eom: EquationsOfMotion, coordinate: sp.Symbol, value) -> tuple[dict, sp.Expr]:
    """Residuals M q'' + h - Q of the remaining equations with ``coordinate`` locked at
    ``value``, and the locked coordinate's own residual."""
    model = eom.model
    subs = _lock_subs(coordinate, value)
    res = eom.residual.subs(subs)
    remaining = {q: tidy(res[i]) for i, q in enumerate(model.coordinates) if q != coordinate}
    locked = tidy(res[model.coordinates.index(coordinate)])
    return remaining, locked


def check_lock_reduction(source: Model, coordinate: sp.Symbol, value, target: Model,
                         locked_input: sp.Symbol | None = None) -> ReductionReport:
    """Lock ``coordinate`` of ``source`` at ``value`` and compare with ``target``.

    The remaining coordinates of the source must be the target's coordinates.
    Energies and input power are compared too (paper eq. 19-21 vs 24-26).
    """
    src, tgt = derive(source), derive(target)
    remaining, locked = lock(src, coordinate, value)
    if tuple(remaining) != target.coordinates:
        raise ValueError(f"coordinates left after locking {coordinate} are "
                         f"{[q.name for q in remaining]}, target has {[q.name for q in target.coordinates]}")
    residuals = {q.name: is_zero(remaining[q] - tgt.residual[i]) for i, q in enumerate(target.coordinates)}
    subs = _lock_subs(coordinate, value)
    energy = {name: is_zero(sp.sympify(a).subs(subs) - b) for name, a, b in (
        ("T", source.kinetic, target.kinetic), ("U", source.potential, target.potential),
        ("P", source.power, target.power))}
    used = set().union(*(e.free_symbols for e in remaining.values()))
    dropped = tuple(u.name for u in source.inputs if u not in used)
    constraint = None
    if locked_input is not None:
        # Q is linear in the inputs, so the locked equation is too: solve it by hand.
        coeff = sp.diff(locked, locked_input)
        if coeff != 0 and sp.diff(coeff, locked_input) == 0:
            constraint = sp.Eq(locked_input, tidy(locked_input - locked / coeff))
    passed = all(r == 0 for r in residuals.values()) and all(r == 0 for r in energy.values())
    return ReductionReport(source.name, target.name, f"{coordinate} = {value}", passed,
                           residuals, energy, dropped, constraint)


def pullback(eom: EquationsOfMotion, mapping: dict, new_coordinates) -> sp.Matrix:
    """Equations of motion of ``eom`` in new coordinates q_old = f(q_new).

    Returns J^T (M q_old'' + h - Q) with q_old, q_old', q_old'' expressed in the
    new coordinates (J = dq_old/dq_new): Euler-Lagrange equations transform
    covariantly, so these equal the EL equations of the transformed Lagrangian.
    """

    old = eom.model.coordinates
    f = sp.Matrix([mapping[q] for q in old])
    J = f.jacobian(sp.Matrix(new_coordinates))
    subs = {}
    for q, fq in zip(old, f):
        subs[q] = fq
        subs[dot(q)] = time_derivative(fq, new_coordinates)
        subs[ddot(q)] = time_derivative(fq, new_coordinates, order=2)
    return (J.T * eom.residual.subs(subs, simultaneous=True)).applyfunc(tidy)


def lemma_2_1() -> ReductionReport:
    """The paper's Lemma 2.1: minitaur with l locked at r is lemma_acrobot."""

    return check_lock_reduction(minitaur.MODEL, minitaur.l, lemma_acrobot.r, lemma_acrobot.MODEL,
                                locked_input=minitaur.F)
