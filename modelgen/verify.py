"""The checks behind `modelgen verify`: each returns (name, passed, detail)."""
from __future__ import annotations

import ctypes
import shutil

import numpy as np
import sympy as sp

from modelgen import config
from modelgen.build import build_outputs
from modelgen.errors import InputError, VerificationError
from modelgen.sim import load_library
from modelgen.symbolic import models, paper
from modelgen.symbolic.kinematics import FiveBarLeg
from modelgen.symbolic.linearization import check_equilibrium, linearize, linearize_numeric
from modelgen.symbolic.mechanics import derive, derive_implicit, is_zero
from modelgen.symbolic.model import Model
from modelgen.symbolic.models import lemma_acrobot, minitaur
from modelgen.symbolic.numerics import casadi_model
from modelgen.symbolic.reduction import lemma_2_1


def el_matches_paper(model: Model):
    eom = derive(model)
    bad = []
    for i, (lhs, rhs) in enumerate(paper.EQUATIONS_OF_MOTION):
        r = is_zero(eom.residual[i] - (lhs - rhs))
        if r != 0:
            bad.append(f"eq. {14 + i}: {r}")
    return "Euler-Lagrange equations = paper eq. 14-16", not bad, "; ".join(bad)


def mass_matrix_spd(model: Model, values: dict, samples: int = 200, seed: int = 0):
    eom = derive(model)
    ok = eom.M == eom.M.T
    f = sp.lambdify(model.coordinates, eom.M.subs({model.symbol(k): v for k, v in values.items()}), "numpy")
    rng = np.random.default_rng(seed)
    ranges = [_sample_range(model, values, s) for s in model.coordinates]
    worst = np.inf
    for _ in range(samples):
        q = [rng.uniform(lo, hi) for lo, hi in ranges]
        worst = min(worst, np.linalg.eigvalsh(np.array(f(*q), dtype=float)).min())
    return ("M symmetric, positive definite at sampled states", bool(ok and worst > 0),
            "" if ok and worst > 0 else f"symmetric={ok}, smallest eigenvalue {worst:g}")


def _sample_range(model, values, symbol):
    """Leg lengths inside the leg's reach, angles anywhere."""
    if model.extras.get("leg_length") == symbol.name:
        L1, L2 = (values[n] for n in model.extras["leg"])
        return L2 - L1, L1 + L2
    return -np.pi, np.pi


def lemma():
    r = lemma_2_1()
    return "Lemma 2.1: minitaur with l locked = lemma_acrobot, F drops out", \
        r.passed and r.dropped_inputs == ("F",), "; ".join(s.strip() for s in r.lines()[1:])


def equilibrium(model: Model):
    try:
        check_equilibrium(derive(model), dict(model.equilibrium))
        return "declared equilibrium is an equilibrium", True, ""
    except VerificationError as exc:
        return "declared equilibrium is an equilibrium", False, str(exc)


def ab_match_paper(model: Model):
    lin = linearize(model)
    A, B = paper.linearization()
    dA = (lin.A - A).applyfunc(is_zero)
    dB = (lin.B - B).applyfunc(is_zero)
    ok = dA == sp.zeros(*A.shape) and dB == sp.zeros(*B.shape)
    return "A, B = paper eq. 29-30", ok, "" if ok else f"A - A_paper = {dA}, B - B_paper = {dB}"


def decoupling(model: Model):
    """The l subsystem (states 0, 3; input F) decouples from (gamma, phi); that block is
    the linearized lemma_acrobot with r = delta."""
    lin = linearize(model)
    l_idx, a_idx = [0, 3], [1, 2, 4, 5]
    cross = [lin.A[i, j] for i in l_idx for j in a_idx] + [lin.A[i, j] for i in a_idx for j in l_idx]
    cross += [lin.B[i, 1] for i in l_idx] + [lin.B[i, 0] for i in a_idx]
    acro = linearize(lemma_acrobot.MODEL)
    sub = {lemma_acrobot.r: minitaur.delta}
    dA = (lin.A.extract(a_idx, a_idx) - acro.A.subs(sub)).applyfunc(is_zero)
    dB = (lin.B.extract(a_idx, [1]) - acro.B.subs(sub)).applyfunc(is_zero)
    ok = all(c == 0 for c in cross) and all(e == 0 for e in dA) and all(e == 0 for e in dB)
    return "l subsystem decouples; (gamma, phi) block = linearized lemma_acrobot (r = delta)", ok, \
        "" if ok else f"cross terms {cross}, dA {dA}, dB {dB}"


def casadi_jacobians(model: Model, values: dict, tol: float = 1e-9):
    cm = casadi_model(model)
    A, B, x_eq, u_eq = linearize_numeric(model, values)
    Ac, Bc = cm.jacobians(x_eq, u_eq, [values[n] for n in cm.parameter_names])
    err = max(np.abs(A - Ac).max(), np.abs(B - Bc).max())
    return f"A, B = CasADi AD at the equilibrium (tol {tol:g})", bool(err <= tol), f"max error {err:.3g}"


def kinematics_round_trip(model: Model, values: dict, samples: int = 2000, tol: float = 1e-12):
    L1, L2 = (values[n] for n in model.extras["leg"])
    leg = FiveBarLeg(L1, L2)
    rng = np.random.default_rng(1)
    l = rng.uniform(L2 - L1, L1 + L2, samples) * 0.999 + 0.0005 * (L1 + L2)
    gamma, phi = rng.uniform(-1, 1, samples), rng.uniform(0.5, 2.6, samples)
    th1, th2 = leg.inverse_numeric(l, gamma, phi)
    l2, g2 = leg.forward_numeric(th1, th2, phi)
    th1b, th2b = leg.inverse_numeric(l2, g2, phi)
    err = max(np.abs(l2 - l).max(), np.abs(g2 - gamma).max(), np.abs(th1b - th1).max(), np.abs(th2b - th2).max())
    return f"5-bar kinematics forward/inverse round trip ({samples} points, tol {tol:g})", \
        bool(err <= tol), f"max error {err:.3g}"


def massless_limit(model: Model):
    """minitaur_legs with m_u = m_l = 0 is the paper's model: M, h, Q and the equilibrium."""
    ml = models.module("minitaur_legs")
    zero = {ml.m_u: 0, ml.m_l: 0}
    a, b = derive(model), derive(minitaur.MODEL)
    bad = [f"{name}[{i}]" for name, X, Y in (("M", a.M, b.M), ("h", a.h, b.h), ("Q", a.Q, b.Q))
           for i, (x, y) in enumerate(zip(X, Y)) if is_zero(x.subs(zero) - y) != 0]
    eq = dict(model.equilibrium)
    bad += [f"equilibrium {s}" for s, v in minitaur.MODEL.equilibrium if is_zero(eq[s].subs(zero) - v) != 0]
    return "with link masses 0: M, h, Q, equilibrium = the massless minitaur model's (symbolic)", not bad, \
        ", ".join(bad)


def link_geometry(model: Model, values: dict, samples: int = 500, tol: float = 1e-12):
    """The links' positions follow the 5-bar's own kinematics (modelgen.symbolic.kinematics, eq. 3-4):
    from the motor angles, the knees are at L1 from the hip and L2 from the toe, and each link's
    middle is where the model puts its mass."""
    ml = models.module("minitaur_legs")
    vals = {model.symbol(k): v for k, v in values.items()}
    coords = model.coordinates
    pos = sp.lambdify(coords, [model.explicit(sp.Matrix.hstack(*ml.upper, *ml.lower)).subs(vals)], "numpy")
    L1, L2 = (values[n] for n in model.extras["leg"])
    leg = FiveBarLeg(L1, L2)
    rng = np.random.default_rng(2)
    worst = 0.0
    for _ in range(samples):
        l = rng.uniform(L2 - L1, L1 + L2) * 0.998 + 0.001 * (L1 + L2)
        gamma, phi = rng.uniform(-1, 1), rng.uniform(0.5, 2.6)
        th = np.ravel(leg.inverse_numeric(l, gamma, phi))
        hip = np.array([-l * np.sin(gamma), l * np.cos(gamma)])
        # motor angles run clockwise from the body axis (angle phi): link angle phi - theta
        knees = [hip + L1 * np.array([np.cos(phi - t), np.sin(phi - t)]) for t in th]
        want = np.column_stack([(hip + k) / 2 for k in knees] + [k / 2 for k in knees])
        got = np.array(pos(l, gamma, phi)[0], dtype=float)
        closure = max(abs(np.hypot(*k) - L2) for k in knees)
        worst = max(worst, np.abs(got - want).max(), closure)
    return f"link middles = 5-bar kinematics (eq. 3-4) at {samples} states (tol {tol:g})", bool(worst <= tol), \
        f"max error {worst:.3g}"


def energy_balance(model: Model):
    """d(T + U)/dt = P - 2D along the equations of motion, symbolically, for any model:
    with M q'' = Q - h, d(T+U)/dt = dE/dq q' + q'^T (Q - h). It fails when h misses or
    mangles a term of T, U or D. Named functions stay opaque (the identity holds for any a(q))."""
    eom = derive_implicit(model)
    q, qd = sp.Matrix(model.coordinates), sp.Matrix(model.velocities)
    E = sp.sympify(model.kinetic) + sp.sympify(model.potential)
    dE = (sp.Matrix([E]).jacobian(q) * qd)[0] + (qd.T * (eom.Q - eom.h))[0]
    r = is_zero(dE - (sp.sympify(model.power) - 2 * sp.sympify(model.dissipation)))
    return "energy balance d(T+U)/dt = P - 2D along the equations (symbolic)", r == 0, "" if r == 0 else \
        f"residual {r}"


FD_STEP = 1e-6      # central differences of the double C forward dynamics
FD_TOL = 1e-9       # relative to the largest entry; measured at most 7e-11 (minitaur, acrobot, reaction wheel)


def c_checks(model: Model, cfg):
    """The generated C itself, compiled on this machine: A, B by central differences of the
    double header's forward dynamics against the symbolic linearization, and the header's
    self-test (known answers from the Python references) in float and double."""

    name_fd = f"A, B = central differences of the generated C forward dynamics (double, h {FD_STEP:g}, tol {FD_TOL:g})"
    name_st = "generated C header's self-test = the Python references (float and double)"
    if shutil.which("gcc") is None:
        return [(name_fd, None, "no gcc on PATH"), (name_st, None, "no gcc on PATH")]
    failed, fd = [], None
    for scalar in ("double", "float"):
        c = cfg.with_scalar(scalar)
        files, _ = build_outputs(model, c)
        P, r = c.prefix, f"{c.prefix}_real"
        shim = (f'#include "{P}.h"\n'
                f"int mg_fd(const {r} *x, const {r} *u, {r} *xdot);\n"
                f"int mg_fd(const {r} *x, const {r} *u, {r} *xdot) {{ return {P}_forward_dynamics(x, u, xdot); }}\n"
                "int mg_self_test(void);\n"
                f"int mg_self_test(void) {{ return {P}_self_test(); }}\n")
        lib = load_library({f"{P}.h": files[f"{P}.h"], "sim.c": shim})
        n = lib.mg_self_test()
        if n != 0:
            failed.append(f"{scalar}: check {n} failed")
        if scalar == "double":
            A, B, x_eq, u_eq = linearize_numeric(model, cfg.parameters)
            dp = ctypes.POINTER(ctypes.c_double)
            nx, nu = len(x_eq), len(u_eq)

            def f(x, u):
                x, u, xd = (np.ascontiguousarray(v, dtype=np.float64) for v in (x, u, np.zeros(nx)))
                lib.mg_fd(x.ctypes.data_as(dp), u.ctypes.data_as(dp), xd.ctypes.data_as(dp))
                return xd
            h = FD_STEP
            Af = np.column_stack([(f(x_eq + h * e, u_eq) - f(x_eq - h * e, u_eq)) / (2 * h) for e in np.eye(nx)])
            Bf = np.column_stack([(f(x_eq, u_eq + h * e) - f(x_eq, u_eq - h * e)) / (2 * h) for e in np.eye(nu)])
            scale = max(np.abs(A).max(), np.abs(B).max(), 1.0)
            err = max(np.abs(Af - A).max(), np.abs(Bf - B).max()) / scale
            fd = (name_fd, bool(err <= FD_TOL), f"max relative error {err:.3g}")
    return [fd, (name_st, not failed, "; ".join(failed))]


def default_values(model: Model) -> dict | None:
    """Numeric parameter values for the numeric checks: the built-in model's config."""
    cfg = default_config(model)
    if cfg is not None:
        return cfg.parameters
    if model.name == "lemma_acrobot":
        p = config.builtin("minitaur").parameters
        return {"m": p["m"], "I_b": p["I_b"], "L": p["L"], "g": p["g"], "r": p["delta"]}
    return None


def default_config(model: Model):
    """A built-in model's built-in config (a user model's numbers come from its CONFIG)."""
    if not models.is_builtin(model.name) or models.get(model.name) is not model:
        return None
    try:
        return config.builtin(model.name)
    except InputError:
        return None


def checks(model: Model, values: dict | None = None, cfg=None):
    """All checks for ``model``, as callables returning (name, passed, detail), or a list of
    them; passed is None for a check that does not apply, with the reason as detail. ``cfg``:
    the config for the numeric and C checks (default: the model's built-in one, if any)."""
    cfg = cfg if cfg is not None else (default_config(model) if values is None else None)
    if values is None:
        values = cfg.parameters if cfg is not None else default_values(model)
    out = [lambda: equilibrium(model), lambda: energy_balance(model)]
    if model.name == "minitaur":
        out += [lambda: el_matches_paper(model), lemma, lambda: ab_match_paper(model), lambda: decoupling(model)]
    else:
        why = "paper-specific: the minitaur model only"
        out += [lambda: ("Euler-Lagrange equations = paper eq. 14-16; Lemma 2.1; A, B = eq. 29-30", None, why)]
    if model.name == "minitaur_legs":
        out.append(lambda: massless_limit(model))
    if values is not None:
        out += [lambda: mass_matrix_spd(model, values), lambda: casadi_jacobians(model, values)]
        if model.extras.get("leg"):
            out.append(lambda: kinematics_round_trip(model, values))
        else:
            out.append(lambda: ("5-bar kinematics round trip", None, "the model has no 5-bar leg"))
        if model.name == "minitaur_legs":
            out.append(lambda: link_geometry(model, values))
    else:
        out.append(lambda: ("M symmetric positive definite; A, B = CasADi AD", None,
                            "no parameter values: give a CONFIG"))
    if cfg is not None:
        out.append(lambda: c_checks(model, cfg))
    else:
        out.append(lambda: ("the generated C (finite differences, self-test)", None, "no config: give a CONFIG"))
    return out


def run_checks(model: Model, values: dict | None = None, cfg=None) -> list:
    """Every check's (name, passed, detail), flattened."""
    results = []
    for check in checks(model, values, cfg):
        r = check()
        results += r if isinstance(r, list) else [r]
    return results
