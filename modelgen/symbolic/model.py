"""Model API: one declaration per model, the single source of truth.

A model declares its generalized coordinates, parameters, inputs, kinetic and
potential energy, input power and (optionally) Rayleigh dissipation. Everything
else (equations of motion, linearization, C code, simulation) is derived.

Coordinates are plain sympy symbols; their velocities and accelerations are the
symbols ``<name>_dot`` and ``<name>_ddot`` (see :func:`dot`, :func:`ddot`), so
expressions stay ordinary functions of (q, q', q'') and differentiate fast.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Mapping

import sympy as sp
from sympy.core.function import AppliedUndef

from modelgen.errors import ModelError
from modelgen.identifiers import C_KEYWORDS, CXX_KEYWORDS, IDENTIFIER


def dot(q: sp.Symbol) -> sp.Symbol:
    """The velocity symbol of coordinate ``q`` (``q_dot``), real like ``q``."""
    return sp.Symbol(f"{q.name}_dot", real=True)


def ddot(q: sp.Symbol) -> sp.Symbol:
    """The acceleration symbol of coordinate ``q`` (``q_ddot``)."""
    return sp.Symbol(f"{q.name}_ddot", real=True)


def time_derivative(expr: sp.Expr, coordinates, order: int = 1) -> sp.Expr:
    """d/dt of ``expr(q, q')`` along a trajectory (chain rule over q and q')."""
    result = sp.sympify(expr)
    for _ in range(order):
        result = sum(
            (sp.diff(result, q) * dot(q) + sp.diff(result, dot(q)) * ddot(q) for q in coordinates),
            sp.Integer(0),
        )
    return result


def explicit(expr, definitions) -> sp.Expr:
    """``expr`` with the named functions of ``definitions`` ((f(q), closed form), ...) and
    their derivatives replaced by the closed forms."""
    expr = sp.sympify(expr)
    if not definitions or not expr.atoms(AppliedUndef):
        return expr
    closed = dict(definitions)
    derivs = {d: sp.diff(closed[d.expr], *d.variable_count) for d in expr.atoms(sp.Derivative)
              if d.expr in closed}
    return expr.xreplace(derivs).xreplace(closed)


@dataclass(frozen=True)
class Parameter:
    symbol: sp.Symbol
    unit: str
    description: str

    @property
    def name(self) -> str:
        return self.symbol.name


@dataclass(frozen=True)
class Model:
    """A Lagrangian model with generalized forces from an input power.

    ``power`` is P(q, q', u), linear in q'; the generalized forces are
    Q_a = dP/d(a') (paper eq. 12-13). ``dissipation`` is Rayleigh's function
    D(q, q'), entering the equations as + dD/dq'.
    ``equilibrium`` maps coordinates and inputs to their (symbolic) values at the
    operating point; velocities there are zero. ``com`` and ``total_mass``, when
    given, let the tool compute the ground reaction force of a massless-leg model
    (GRF = m (a_com + g), paper section 6).
    """

    name: str
    coordinates: tuple[sp.Symbol, ...]
    parameters: tuple[Parameter, ...]
    inputs: tuple[sp.Symbol, ...]
    kinetic: sp.Expr
    potential: sp.Expr
    power: sp.Expr
    dissipation: sp.Expr = sp.Integer(0)
    equilibrium: tuple[tuple[sp.Symbol, sp.Expr], ...] = ()
    coordinate_units: tuple[str, ...] = ()
    input_units: tuple[str, ...] = ()
    description: str = ""
    com: tuple[sp.Expr, sp.Expr] | None = None
    total_mass: sp.Expr | None = None
    gravity: sp.Symbol | None = None
    extras: Mapping[str, object] = field(default_factory=dict, compare=False, hash=False)
    # Named functions of the coordinates, e.g. ((a(l), acos(...)),): the energies may use a(l)
    # opaquely, so derivation works on compact trig polynomials; the closed forms (and their
    # derivatives) go in after derivation (see `explicit`).
    definitions: tuple[tuple[sp.Expr, sp.Expr], ...] = ()

    def __post_init__(self):
        self._check_declaration()
        names = [s.name for s in self.coordinates + self.inputs] + [p.name for p in self.parameters]
        names += [dot(q).name for q in self.coordinates]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ModelError(f"model {self.name!r}: symbol names used twice: {', '.join(dupes)}")
        known = set(self.coordinates) | set(self.velocities) | set(self.inputs) | set(self.parameter_symbols)
        defined = set()
        for f, closed in self.definitions:
            if not isinstance(f, AppliedUndef) or not f.args or not set(f.args) <= set(self.coordinates):
                raise ModelError(f"model {self.name!r}: definition {f} must be a named function of coordinates, "
                                 "like sp.Function('a')(l)")
            if sp.sympify(closed).free_symbols - known or sp.sympify(closed).atoms(AppliedUndef):
                raise ModelError(f"model {self.name!r}: definition of {f} must be closed-form in coordinates "
                                 "and parameters")
            defined.add(f.func)
        for what, expr in (("kinetic", self.kinetic), ("potential", self.potential),
                           ("power", self.power), ("dissipation", self.dissipation)):
            unknown = sp.sympify(expr).free_symbols - known
            undefined = {f.func for f in sp.sympify(expr).atoms(AppliedUndef)} - defined
            if undefined:
                raise ModelError(f"model {self.name!r}: {what} energy uses functions without a definition: "
                                 f"{', '.join(sorted(str(f) for f in undefined))}")
            if unknown:
                raise ModelError(f"model {self.name!r}: {what} energy uses undeclared symbols "
                                 f"{', '.join(sorted(s.name for s in unknown))}")
        bad_power = [u.name for u in self.inputs if sp.diff(self.power, u, 2) != 0]
        if bad_power or any(sp.diff(self.power, v, 2) != 0 for v in self.velocities):
            raise ModelError(f"model {self.name!r}: input power must be bilinear in inputs and velocities")

    def explicit(self, expr) -> sp.Expr:
        """``expr`` with the model's named functions (and their derivatives) in closed form."""
        return explicit(expr, self.definitions)

    def _check_declaration(self):
        """The shape of the declaration: what a model file most often gets wrong."""
        who = f"model {self.name!r}"
        for field_name in ("coordinates", "parameters", "inputs", "equilibrium"):
            if not isinstance(getattr(self, field_name), tuple):
                raise ModelError(f"{who}: {field_name} must be a tuple, got {type(getattr(self, field_name)).__name__}")
        if not self.coordinates:
            raise ModelError(f"{who}: needs at least one coordinate")
        if not self.inputs:
            raise ModelError(f"{who}: needs at least one input (nothing to control)")
        for what, syms in (("coordinate", self.coordinates), ("input", self.inputs)):
            for s in syms:
                if not isinstance(s, sp.Symbol):
                    raise ModelError(f"{who}: {what} {s!r} must be a sympy Symbol")
        for p in self.parameters:
            if not isinstance(p, Parameter) or not isinstance(p.symbol, sp.Symbol):
                raise ModelError(f"{who}: parameters must be Parameter(symbol, unit, description), got {p!r}")
            if not (isinstance(p.unit, str) and isinstance(p.description, str)):
                raise ModelError(f"{who}: parameter {p.symbol}: unit and description must be strings")
        for s in self.coordinates + self.inputs + tuple(p.symbol for p in self.parameters):
            # these names become C identifiers (parameters) and the header's comments
            if not IDENTIFIER.fullmatch(s.name) or s.name in C_KEYWORDS | CXX_KEYWORDS or "__" in s.name:
                raise ModelError(f"{who}: symbol name {s.name!r} must be a C identifier (a letter, then letters, "
                                 "digits or _; no keyword, no double underscore)")
        for what, units, syms in (("coordinate_units", self.coordinate_units, self.coordinates),
                                  ("input_units", self.input_units, self.inputs)):
            if units and len(units) != len(syms):
                raise ModelError(f"{who}: {what} has {len(units)} entries for {len(syms)} symbols")
        for name in ("kinetic", "potential", "power", "dissipation"):
            try:
                sp.sympify(getattr(self, name), strict=True)
            except (sp.SympifyError, TypeError):
                raise ModelError(f"{who}: {name} must be a sympy expression, got {getattr(self, name)!r}") from None
        try:
            eq = dict(self.equilibrium)
        except (TypeError, ValueError):
            raise ModelError(f"{who}: equilibrium must be ((symbol, value), ...)") from None
        if not eq:
            return  # derivation needs none; linearization and design ask for it (require_equilibrium)
        missing = [s.name for s in self.coordinates + self.inputs if s not in eq]
        if missing:
            raise ModelError(f"{who}: equilibrium gives no value for {', '.join(missing)}")
        extra = [str(s) for s in eq if s not in self.coordinates + self.inputs]
        if extra:
            raise ModelError(f"{who}: equilibrium names {', '.join(extra)}, not coordinates or inputs")
        params = set(self.parameter_symbols)
        for s, v in self.equilibrium:
            free = sp.sympify(v).free_symbols - params
            if free:
                raise ModelError(f"{who}: equilibrium value of {s} uses {', '.join(sorted(map(str, free)))}, "
                                 "which are not parameters")

    def require_equilibrium(self):
        if not self.equilibrium:
            raise ModelError(f"model {self.name!r}: no equilibrium: give equilibrium=((q, value), ..., (u, value), "
                             "...) for every coordinate and input (the operating point of the design)")

    @property
    def energy(self) -> sp.Expr:
        """Total energy T + U in closed form."""
        return self.explicit(self.kinetic + self.potential)

    @property
    def velocities(self) -> tuple[sp.Symbol, ...]:
        return tuple(dot(q) for q in self.coordinates)

    @property
    def accelerations(self) -> tuple[sp.Symbol, ...]:
        return tuple(ddot(q) for q in self.coordinates)

    @property
    def states(self) -> tuple[sp.Symbol, ...]:
        """State vector x = (q, q') in declaration order (paper eq. 28)."""
        return self.coordinates + self.velocities

    @property
    def parameter_symbols(self) -> tuple[sp.Symbol, ...]:
        return tuple(p.symbol for p in self.parameters)

    @property
    def lagrangian(self) -> sp.Expr:
        return self.kinetic - self.potential

    def parameter(self, name: str) -> Parameter:
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(name)

    @property
    def equilibrium_point(self) -> dict[sp.Symbol, sp.Expr]:
        """Coordinates, velocities (zero) and inputs at the declared operating point."""
        point = {v: sp.Integer(0) for v in self.velocities}
        point.update(dict(self.equilibrium))
        return point

    def symbol(self, name: str) -> sp.Symbol:
        """Any symbol of the model by name (coordinate, velocity, input or parameter)."""
        for s in self.states + self.inputs + self.parameter_symbols:
            if s.name == name:
                return s
        raise KeyError(name)


def model_hash(model: Model) -> str:
    """A stable hash of the model declaration (sympy's printing is canonical)."""
    parts = [model.name, repr([s.name for s in model.coordinates]), repr([u.name for u in model.inputs]),
             repr([(p.name, p.unit) for p in model.parameters])]
    parts += [sp.srepr(sp.sympify(e)) for e in (model.kinetic, model.potential, model.power, model.dissipation)]
    parts += [sp.srepr(d) for d in model.definitions]
    parts += [f"{s.name}={sp.srepr(v)}" for s, v in model.equilibrium]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]
