"""Euler-Lagrange equations in the form M(q) q'' + h(q, q') = Q(q, u).

With T = 1/2 q'^T M(q) q', d/dt(dT/dq') = M q'' + (d/dq)(dT/dq') q', so
h = (d/dq)(dT/dq') q' - dT/dq + dU/dq + dD/dq' and Q = dP/dq' (paper eq. 13).
Working with plain symbols for q and q' keeps this to a handful of derivatives.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import sympy as sp
from sympy.simplify.fu import TR10i

from modelgen.errors import ModelError
from modelgen.symbolic.model import Model


@dataclass(frozen=True)
class EquationsOfMotion:
    model: Model
    M: sp.ImmutableMatrix  # mass matrix, symmetric
    h: sp.ImmutableMatrix  # Coriolis, centrifugal, gravity and damping terms
    Q: sp.ImmutableMatrix  # generalized input forces

    @property
    def residual(self) -> sp.Matrix:
        """M q'' + h - Q, zero along every solution."""
        qdd = sp.Matrix(self.model.accelerations)
        return self.M * qdd + self.h - self.Q

    @property
    def input_matrix(self) -> sp.Matrix:
        """dQ/du: the generalized forces are linear in the inputs."""
        return self.Q.jacobian(sp.Matrix(self.model.inputs))


@lru_cache(maxsize=None)
def derive(model: Model) -> EquationsOfMotion:
    """The equations of motion in closed form."""
    eom = derive_implicit(model)
    if not model.definitions:
        return eom
    return EquationsOfMotion(model, *(sp.ImmutableMatrix(X.applyfunc(model.explicit)) for X in (eom.M, eom.h, eom.Q)))


def _velocity_terms(T: sp.Expr, qd) -> dict:
    """T as {exponents of q': coefficient(q)}: expanded T is a sum of products, and each
    product splits into a power product of the velocities and a coefficient free of them."""
    terms: dict = {}
    index = {v: i for i, v in enumerate(qd)}
    for term in sp.Add.make_args(T):
        coeff, vel = term.as_independent(*qd, as_Add=False)
        powers = [0] * len(qd)
        for base, exp in vel.as_powers_dict().items():
            if base not in index or not (exp.is_Integer and exp > 0):
                return {}  # not a polynomial in q' (the caller falls back to plain derivatives)
            powers[index[base]] += int(exp)
        key = tuple(powers)
        terms[key] = terms.get(key, sp.Integer(0)) + coeff
    return terms


def _monomial(qd, powers) -> sp.Expr:
    return sp.Mul(*(v ** k for v, k in zip(qd, powers)))


@lru_cache(maxsize=None)
def derive_implicit(model: Model) -> EquationsOfMotion:
    """The equations of motion with the model's named functions (model.definitions) kept
    opaque: compact trig polynomials for symbolic work such as the LDL^T of M."""
    q = list(model.coordinates)
    qd = list(model.velocities)
    n = len(q)
    T = sp.expand(model.kinetic)
    terms = _velocity_terms(T, qd)
    if not terms and T != 0:  # T is not polynomial in q': differentiate it as it stands
        dT_dqd = sp.Matrix([T]).jacobian(sp.Matrix(qd)).T
        M = dT_dqd.jacobian(sp.Matrix(qd))
        dT_dq = sp.Matrix([T]).jacobian(sp.Matrix(q)).T
        coriolis = dT_dqd.jacobian(sp.Matrix(q)) * sp.Matrix(qd)
    else:
        # T = sum_a c_a(q) q'^a: every derivative below acts on a monomial (by its exponents)
        # or on a small coefficient c_a, never on the whole expanded T.
        dc = {(a, j): sp.diff(c, q[j]) for a, c in terms.items() for j in range(n)}
        shift = lambda a, i, k=1: tuple(e - k if m == i else e for m, e in enumerate(a))
        M = sp.zeros(n, n)
        dT_dq = sp.zeros(n, 1)
        coriolis = sp.zeros(n, 1)  # (d/dq)(dT/dq') q'
        for a, c in terms.items():
            for j in range(n):
                dT_dq[j] += dc[a, j] * _monomial(qd, a)
            for i in range(n):
                if a[i] == 0:
                    continue
                da = shift(a, i)
                coriolis[i] += a[i] * sum((dc[a, j] * _monomial(qd, da) * qd[j] for j in range(n)), sp.Integer(0))
                for k in range(n):
                    if da[k]:
                        M[i, k] += a[i] * da[k] * c * _monomial(qd, shift(da, k))
    if any(sp.diff(entry, v) != 0 for entry in M for v in qd):
        raise ModelError(f"model {model.name!r}: kinetic energy is not quadratic in the velocities")
    h = (coriolis - dT_dq
         + sp.Matrix([model.potential]).jacobian(sp.Matrix(q)).T
         + sp.Matrix([model.dissipation]).jacobian(sp.Matrix(qd)).T)
    Q = sp.Matrix([model.power]).jacobian(sp.Matrix(qd)).T
    return EquationsOfMotion(model, sp.ImmutableMatrix(M.applyfunc(tidy)),
                             sp.ImmutableMatrix(h.applyfunc(tidy)), sp.ImmutableMatrix(Q))


def _even_sin_power(e) -> bool:
    return e.is_Pow and isinstance(e.base, sp.sin) and e.exp.is_Integer and e.exp.is_even


def tidy(expr: sp.Expr) -> sp.Expr:
    """A cheap, deterministic trig tidy: sin^2 = 1 - cos^2, then sums of products of
    sin/cos into sin/cos of sums (TR10i). Far faster than trigsimp on EL terms."""
    expr = sp.expand(expr)
    expr = expr.replace(_even_sin_power, lambda p: (1 - sp.cos(p.base.args[0]) ** 2) ** (p.exp // 2))
    return TR10i(sp.expand(expr))


def is_zero(expr: sp.Expr) -> sp.Expr:
    """``expr`` reduced to 0 if it is identically zero: the cheap tidy first, simplify
    only when that is not enough (so a true residual is shown simplified)."""
    t = tidy(expr)
    return t if t == 0 else sp.simplify(t)
