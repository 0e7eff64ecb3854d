"""A model's mirror symmetry, proven from its Lagrangian before anything relies on it.

A model may declare a reflection in ``extras["mirror"]``: a substitution q_i -> s_i q_i + c_i
(s_i = +-1, c_i a number) for some coordinates and u_j -> s_j u_j for some inputs; the rest are
fixed. With constant Jacobian S = diag(s), the Euler-Lagrange residual of the mirrored motion is
S times the residual of the motion (E(Rq, S q', S q'', s u) = S E(q, q', q'', u)) exactly when
the Lagrangian and the dissipation are invariant and the input power is too: then the mirror of
every solution is a solution under the mirrored inputs. ``mirror(model)`` checks those
invariances, that the operating point is fixed, and (with ``com``) that the COM reflects about
the vertical through the contact (x_cm -> -x_cm, y_cm -> y_cm), so the ground and the contact
forces mirror too; a declaration that fails any of them is refused in one line.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy as sp

from modelgen.errors import ModelError
from modelgen.symbolic.mechanics import is_zero
from modelgen.symbolic.model import Model, dot


@dataclass(frozen=True)
class Mirror:
    """x = (q, q') -> (s q + c, s q'), u -> s_u u: a proven symmetry of the model's dynamics."""
    q_sign: tuple[int, ...]
    q_offset: tuple[float, ...]
    u_sign: tuple[int, ...]
    statement: str                       # what was proven, for reports
    substitution: tuple = ()             # ((symbol, exact image), ...): the declaration, for symbolic checks

    def image(self, expr) -> sp.Expr:
        """The mirror image of an expression of the coordinates and inputs (exact)."""
        return sp.sympify(expr).subs(dict(self.substitution), simultaneous=True)

    @property
    def state_sign(self) -> np.ndarray:
        return np.array(self.q_sign * 2, float)

    @property
    def state_offset(self) -> np.ndarray:
        return np.array(self.q_offset + (0.0,) * len(self.q_sign))

    def state(self, x) -> np.ndarray:
        """The mirror of a state (or of every row of an array of states)."""
        x = np.asarray(x, float)
        return x * self.state_sign + self.state_offset

    def inputs(self, u) -> np.ndarray:
        return np.asarray(u, float) * np.array(self.u_sign, float)


def _parse(model: Model, decl) -> tuple[dict, dict]:
    """{symbol: (sign, offset)} for coordinates and {symbol: sign} for inputs, from the declaration."""
    if not isinstance(decl, dict):
        raise ModelError(f"model {model.name!r}: extras['mirror'] must map coordinates and inputs to their mirror "
                         "images, like {gamma: -gamma, phi: pi - phi, tau: -tau}")
    qmap, umap = {}, {}
    for sym, image in decl.items():
        image = sp.sympify(image)
        sign = sp.diff(image, sym)
        offset = sp.expand(image - sign * sym)
        if sign not in (1, -1) or offset.free_symbols:
            raise ModelError(f"model {model.name!r}: mirror of {sym} must be +-{sym} + a number (got {image})")
        if sym in model.coordinates:
            qmap[sym] = (int(sign), offset)
        elif sym in model.inputs and offset == 0:
            umap[sym] = int(sign)
        else:
            raise ModelError(f"model {model.name!r}: mirror maps {sym}, which is not a coordinate or an input "
                             "(inputs map to +-themselves)")
    return qmap, umap


def mirror(model: Model) -> Mirror | None:
    """The model's declared mirror, proven (None if it declares none)."""
    decl = model.extras.get("mirror")
    if not decl:
        return None
    qmap, umap = _parse(model, decl)
    sub = {q: s * q + c for q, (s, c) in qmap.items()}
    sub.update({dot(q): s * dot(q) for q, (s, _) in qmap.items()})
    sub.update({u: s * u for u, s in umap.items()})
    image = lambda e: model.explicit(sp.sympify(e)).subs(sub, simultaneous=True)
    for what, e in (("Lagrangian", model.lagrangian), ("dissipation", model.dissipation), ("input power", model.power)):
        rest = is_zero(image(e) - model.explicit(e))
        if rest != 0:
            raise ModelError(f"model {model.name!r}: the declared mirror is not a symmetry: its {what} changes by {rest}")
    point = model.equilibrium_point
    for sym in list(qmap) + list(umap):
        if sym in point and is_zero(image(sym).subs(point, simultaneous=True) - point[sym]) != 0:
            raise ModelError(f"model {model.name!r}: the declared mirror moves the operating point ({sym} = {point[sym]})")
    if model.com is not None:
        x_cm, y_cm = model.com
        if is_zero(image(x_cm) + model.explicit(x_cm)) != 0 or is_zero(image(y_cm) - model.explicit(y_cm)) != 0:
            raise ModelError(f"model {model.name!r}: the declared mirror does not reflect the COM about the vertical "
                             "through the contact (x_cm -> -x_cm, y_cm -> y_cm)")
    q_sign = tuple(qmap.get(q, (1, 0))[0] for q in model.coordinates)
    q_offset = tuple(float(qmap.get(q, (1, 0))[1]) for q in model.coordinates)
    u_sign = tuple(umap.get(u, 1) for u in model.inputs)
    maps = ", ".join(f"{k} -> {v}" for k, v in decl.items())
    statement = (f"mirror {maps}: Lagrangian, dissipation and input power invariant, the operating point fixed"
                 + (", the COM reflected about the contact's vertical" if model.com is not None else "")
                 + " (proven symbolically)")
    return Mirror(q_sign, q_offset, u_sign, statement, tuple((k, sp.sympify(v)) for k, v in decl.items()))
