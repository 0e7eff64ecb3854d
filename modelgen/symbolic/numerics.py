"""CasADi numerics built from the one sympy source (no second hand-written model).

The sympy expressions of M, h, Q and the energy are translated node by node into
CasADi SX graphs; forward dynamics solve M q'' = Q - h numerically.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import sympy as sp

from modelgen.symbolic.mechanics import EquationsOfMotion, derive
from modelgen.symbolic.model import Model

# CasADi is imported where it is used: ~0.3 s, and a build or a verify without CasADi
# functions never pays it

@lru_cache(maxsize=None)
def _casadi_funcs() -> dict:
    import casadi as ca
    return {"sin": ca.sin, "cos": ca.cos, "tan": ca.tan, "asin": ca.asin, "acos": ca.acos, "atan": ca.atan,
            "atan2": ca.atan2, "exp": ca.exp, "log": ca.log, "sqrt": ca.sqrt, "Abs": ca.fabs,
            "sinh": ca.sinh, "cosh": ca.cosh, "tanh": ca.tanh, "pi": ca.pi}


def to_casadi(exprs, symbols, sx_symbols):
    """Translate sympy expressions into CasADi expressions of ``sx_symbols``."""
    f = sp.lambdify(symbols, list(exprs), modules=[_casadi_funcs()], cse=True)
    return f(*sx_symbols)


@dataclass(frozen=True)
class CasadiModel:
    model: Model
    forward_dynamics: object  # casadi.Function (x, u, p) -> x'
    energy: object            # casadi.Function (x, p) -> T + U
    parameter_names: tuple[str, ...]

    def jacobians(self, x_eq, u_eq, p):
        """A = df/dx, B = df/du by CasADi's AD at (x_eq, u_eq)."""
        import casadi as ca
        x = ca.SX.sym("x", len(self.model.states))
        u = ca.SX.sym("u", len(self.model.inputs))
        pp = ca.SX.sym("p", len(self.parameter_names))
        xdot = self.forward_dynamics(x, u, pp)
        jac = ca.Function("jacobians", [x, u, pp], [ca.jacobian(xdot, x), ca.jacobian(xdot, u)])
        A, B = jac(x_eq, u_eq, p)
        return A.full(), B.full()


@lru_cache(maxsize=None)
def casadi_model(model: Model) -> CasadiModel:
    import casadi as ca
    eom: EquationsOfMotion = derive(model)
    n, k, npar = len(model.coordinates), len(model.inputs), len(model.parameters)
    x = ca.SX.sym("x", 2 * n)
    u = ca.SX.sym("u", k)
    p = ca.SX.sym("p", npar)
    syms = list(model.states) + list(model.inputs) + list(model.parameter_symbols)
    sx = [x[i] for i in range(2 * n)] + [u[i] for i in range(k)] + [p[i] for i in range(npar)]
    flat = list(eom.M) + list(eom.Q - eom.h) + [model.energy]
    vals = to_casadi(flat, syms, sx)
    M = ca.reshape(ca.vertcat(*vals[: n * n]), n, n)
    rhs = ca.vertcat(*vals[n * n: n * n + n])
    qdd = ca.solve(M, rhs)
    xdot = ca.vertcat(x[n:], qdd)
    names = tuple(par.name for par in model.parameters)
    fd = ca.Function(f"{model.name}_forward_dynamics", [x, u, p], [xdot], ["x", "u", "p"], ["xdot"])
    en = ca.Function(f"{model.name}_energy", [x, p], [vals[-1]], ["x", "p"], ["E"])
    return CasadiModel(model, fd, en, names)
