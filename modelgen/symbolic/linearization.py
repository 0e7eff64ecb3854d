"""Equilibrium check and linearization x' = A x + B u in deviation coordinates (eq. 27-30).

M is never inverted symbolically in general: at an equilibrium h - Q = 0, so the
derivative of M^-1 (Q - h) reduces to M0^-1 d(Q - h), and only the constant
matrix M0 = M(q_eq) is solved against.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import sympy as sp

from modelgen.errors import VerificationError
from modelgen.symbolic.mechanics import EquationsOfMotion, derive, is_zero
from modelgen.symbolic.model import Model


@dataclass(frozen=True)
class Linearization:
    model: Model
    A: sp.ImmutableMatrix
    B: sp.ImmutableMatrix
    x_eq: tuple[sp.Expr, ...]  # absolute state at the equilibrium, order of model.states
    u_eq: tuple[sp.Expr, ...]  # holding input, order of model.inputs

    def numeric(self, values: dict):
        """(A, B, x_eq, u_eq) as float numpy arrays for parameter values {name or symbol: float}."""

        subs = {(self.model.symbol(k) if isinstance(k, str) else k): v for k, v in values.items()}
        f = lambda mat: np.array(sp.Matrix(mat).subs(subs).evalf(), dtype=float)
        return (f(self.A), f(self.B), f(sp.Matrix(self.x_eq)).ravel(), f(sp.Matrix(self.u_eq)).ravel())


def equilibrium_values(model: Model, values: dict):
    """The declared operating point as numbers: (x_eq, u_eq) for parameter values {name: float}.
    No linearization or design needed, just the model's declaration."""

    model.require_equilibrium()
    subs = {model.symbol(k): v for k, v in values.items()}
    point = model.equilibrium_point
    x_eq = np.array([float(sp.sympify(point[s]).subs(subs)) for s in model.states])
    u_eq = np.array([float(sp.sympify(point[u]).subs(subs)) for u in model.inputs])
    return x_eq, u_eq


def equilibrium_residual(eom: EquationsOfMotion, point: dict) -> sp.Matrix:
    """h - Q at a point with zero velocity: zero exactly when the point is an equilibrium."""
    model = eom.model
    full = {v: 0 for v in model.velocities}
    full.update(point)
    return (eom.h - eom.Q).subs(full).applyfunc(is_zero)


def check_equilibrium(eom: EquationsOfMotion, point: dict) -> None:
    """Raise VerificationError naming the residual if ``point`` is not an equilibrium."""
    model = eom.model
    missing = [s.name for s in model.coordinates + model.inputs if s not in point]
    if missing:
        raise VerificationError(f"{model.name}: equilibrium point does not give {', '.join(missing)}")
    res = equilibrium_residual(eom, point)
    bad = [(q.name, r) for q, r in zip(model.coordinates, res) if r != 0]
    if bad:
        detail = "; ".join(f"{name} equation residual {r}" for name, r in bad)
        raise VerificationError(f"{model.name}: not an equilibrium: {detail}")


@lru_cache(maxsize=None)
def _linearize(eom: EquationsOfMotion, point_items: tuple) -> Linearization:
    model = eom.model
    point = dict(point_items)
    check_equilibrium(eom, point)
    n = len(model.coordinates)
    full = {v: sp.Integer(0) for v in model.velocities}
    full.update(point)
    rhs = eom.Q - eom.h  # M q'' = rhs
    x = sp.Matrix(model.states)
    M0 = eom.M.subs(full)
    d_rhs_dx = rhs.jacobian(x).subs(full)
    d_rhs_du = rhs.jacobian(sp.Matrix(model.inputs)).subs(full)
    lower_A = M0.LUsolve(d_rhs_dx).applyfunc(sp.factor)
    lower_B = M0.LUsolve(d_rhs_du).applyfunc(sp.factor)
    A = sp.zeros(2 * n, 2 * n)
    A[:n, n:] = sp.eye(n)
    A[n:, :] = lower_A
    B = sp.zeros(2 * n, len(model.inputs))
    B[n:, :] = lower_B
    x_eq = tuple(sp.sympify(full[s]) for s in model.states)
    u_eq = tuple(sp.sympify(point[u]) for u in model.inputs)
    return Linearization(model, sp.ImmutableMatrix(A), sp.ImmutableMatrix(B), x_eq, u_eq)


def linearize(model_or_eom, point: dict | None = None) -> Linearization:
    """Linearize at ``point`` (default: the model's declared equilibrium)."""
    eom = model_or_eom if isinstance(model_or_eom, EquationsOfMotion) else derive(model_or_eom)
    if point is None:
        eom.model.require_equilibrium()
        point = dict(eom.model.equilibrium)
    items = tuple(sorted(((k, sp.sympify(v)) for k, v in point.items()), key=lambda kv: kv[0].name))
    return _linearize(eom, items)


SYMBOLIC_MAX_COORDINATES = 3  # above this, build linearizes numerically (symbolic factoring grows too fast)


def numeric_linearization(model: Model, values: dict, tol: float = 1e-9):
    """(A, B, x_eq, u_eq) as floats without a symbolic A, B: the Jacobians of Q - h and M at
    the equilibrium are evaluated with the parameter values, then M0 is solved numerically.
    The equilibrium is checked numerically: |h - Q| <= tol (relative to the largest
    generalized force at the point), else VerificationError."""

    eom = derive(model)
    x_eq, u_eq = equilibrium_values(model, values)
    n = len(model.coordinates)
    rhs = eom.Q - eom.h
    x, u = sp.Matrix(model.states), sp.Matrix(model.inputs)
    args = list(model.states) + list(model.inputs) + list(model.parameter_symbols)
    f = sp.lambdify(args, [eom.M, rhs, rhs.jacobian(x), rhs.jacobian(u), eom.Q], "numpy", cse=True)
    vals = [*x_eq, *u_eq, *(values[p.name] for p in model.parameters)]
    M0, r0, dx, du, Q0 = (np.atleast_2d(np.array(v, dtype=float)) for v in f(*vals))
    res = np.abs(r0.ravel())
    # the residual's scale: the generalized forces a unit deviation produces there
    if not np.all(res <= tol * max(1.0, float(np.abs(Q0).max()), float(np.abs(dx).max()))):
        bad = "; ".join(f"{q.name} equation residual {r:.3g}" for q, r in zip(model.coordinates, res) if r > 0)
        raise VerificationError(f"{model.name}: not an equilibrium at these parameter values: {bad}")
    A = np.zeros((2 * n, 2 * n))
    A[:n, n:] = np.eye(n)
    A[n:, :] = np.linalg.solve(M0, dx)
    B = np.zeros((2 * n, len(model.inputs)))
    B[n:, :] = np.linalg.solve(M0, du)
    return A, B, x_eq, u_eq


def linearize_numeric(model: Model, values: dict):
    """(A, B, x_eq, u_eq) for a design: from the symbolic linearization for small models
    (exact, and what `derive` prints), numerically for larger ones."""
    if len(model.coordinates) <= SYMBOLIC_MAX_COORDINATES:
        return linearize(model).numeric(values)
    return numeric_linearization(model, values)
