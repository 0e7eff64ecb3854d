"""The toe's ground reaction force, affine in the inputs (issue 24: a controller that keeps the
contact).

For a model with a point toe pinned at the origin and massless legs (``com``, ``total_mass``,
``gravity``), Newton on the whole system gives GRF = m (a_com + g e_y), with
a_com = J(q) q'' + (dJ/dt) q', J = d com / dq. With M q'' + h = Q = B u (the generalized forces
linear in the inputs):

    GRF(u) = G u + g0,   G = m J M^-1 B,   g0 = m (J_dot q' - J M^-1 h) + m g e_y,

so at a given state the friction cone |GRF_x| <= mu GRF_y and a normal-force floor are linear
inequalities in u, which a controller can keep each tick (design.contact).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import sympy as sp

from modelgen.errors import ModelError
from modelgen.symbolic.mechanics import derive


@dataclass(frozen=True)
class ToeForce:
    """GRF = G(x) u + g0(x) of ``model``, numerically at (x, parameters)."""
    model: object
    affine: object   # lambdified: (x..., parameters...) -> (G (2, m), g0 (2,))

    def __call__(self, x, values: dict):
        p = [values[q.name] for q in self.model.parameter_symbols]
        G, g0 = self.affine(*np.asarray(x, float), *p)
        return np.asarray(G, float), np.asarray(g0, float).ravel()

    def force(self, x, u, values: dict) -> np.ndarray:
        G, g0 = self(x, values)
        return G @ np.asarray(u, float) + g0


@lru_cache(maxsize=None)
def toe_force(model) -> ToeForce:
    if model.com is None or model.total_mass is None or model.gravity is None:
        raise ModelError(f"model {model.name!r}: the toe's force needs com, total_mass and gravity")
    eom = derive(model)
    q, qd = sp.Matrix(model.coordinates), sp.Matrix(model.velocities)
    com = sp.Matrix([model.explicit(c) for c in model.com])
    J = com.jacobian(q)
    Jdot_qd = (J * qd).jacobian(q) * qd
    m, g = model.total_mass, model.gravity
    args = list(model.states) + list(model.parameter_symbols)
    # M^-1 stays numeric (a solve per evaluation): the symbolic inverse of M is large
    parts = sp.lambdify(args, [eom.M, eom.input_matrix, eom.h, m * J, m * Jdot_qd, sp.Matrix([0, m * g])],
                        modules="numpy", cse=True)

    def affine(*xp):
        M, B, h, mJ, mJdq, mg = (np.asarray(a, float) for a in parts(*xp))
        sol = np.linalg.solve(M, np.column_stack([B, h.reshape(-1, 1)]))
        G = mJ @ sol[:, :-1]
        g0 = mJdq.ravel() - mJ @ sol[:, -1] + mg.ravel()
        return G, g0

    return ToeForce(model, affine)
