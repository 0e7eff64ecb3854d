"""The generated C functions of the dynamics and the 5-bar leg: sympy kernels (kernels), printed
by c_printer into CFunction bodies with their operation counts."""
from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import sympy as sp

from modelgen.codegen.c_printer import LATENCY, CPrinter, c_literal
from modelgen.codegen.kernels import Kernel, cse_kernel, fold, ldl_substitution, symbolic_ldl
from modelgen.symbolic.kinematics import FiveBarLeg
from modelgen.symbolic.mechanics import derive, derive_implicit
from modelgen.symbolic.model import Model


@dataclass
class CFunction:
    doc: str
    signature: str
    body: str
    ops: dict


def sincos_pairs(kernel: Kernel) -> dict:
    """Temporaries s := sin(a), c := cos(a) of the same angle: {s: (a, s, c)}."""
    sins = {e.args[0]: sym for sym, e in kernel.temporaries if isinstance(e, sp.sin)}
    coss = {e.args[0]: sym for sym, e in kernel.temporaries if isinstance(e, sp.cos)}
    pairs = {}
    for a in sins.keys() & coss.keys():
        pairs[sins[a]] = pairs[coss[a]] = (a, sins[a], coss[a])
    return pairs


def render_kernel(kernel: Kernel, printer: CPrinter, real: str, indent: str = "    ", sincos: str | None = None,
                   sincos_extra: str = "", ordered: bool = False) -> str:
    """C statements of ``kernel``. ``ordered``: sums and products as chains in order of their
    operands' estimated availability (c_printer), for the latency-bound forward dynamics."""
    lines = []
    pairs = sincos_pairs(kernel) if sincos else {}
    emitted = set()
    printer.ready = {} if ordered else None  # each temporary's estimated ready time
    try:
        for sym, expr in kernel.temporaries:
            if sym in pairs:
                a, s, c = pairs[sym]
                if s not in emitted:
                    lines.append(f"{indent}{real} {s.name}, {c.name};")
                    lines.append(f"{indent}{sincos}({printer.doprint(a)}, &{s.name}, &{c.name}{sincos_extra});")
                    emitted |= {s, c}
                    if ordered:
                        printer.ready[s] = printer.ready[c] = printer.latency(a) + LATENCY["call"]
                continue
            lines.append(f"{indent}const {real} {sym.name} = {printer.doprint(expr)};")
            if ordered:
                printer.ready[sym] = printer.latency(expr)
        for target, expr in kernel.outputs:
            lines.append(f"{indent}{target} = {printer.doprint(expr)};")
    finally:
        printer.ready = None
    return "\n".join(lines)


def op_counts(kernel: Kernel, sincos) -> dict:
    """Operation counts, with each paired sin/cos counted as one sincos call."""
    ops = dict(kernel.ops)
    n = len({p[0] for p in sincos_pairs(kernel).values()}) if sincos else 0
    if n:
        ops["sin"] -= n
        ops["cos"] -= n
        ops["sincos"] = n
    return ops


def ops_text(ops) -> str:
    order = ["add", "mul", "div", "neg", "sqrt", "sincos", "sin", "cos", "acos", "pow"]
    keys = order + sorted(k for k in ops if k not in order)
    return ", ".join(f"{ops[k]} {k}" for k in keys if ops.get(k))


SYMBOLIC_LDL_MAX = 3  # coordinates; above, M(q) is factored numerically in the generated C


@lru_cache(maxsize=None)
def model_ldl(model: Model):
    """L D L^T of M, once per model (the costly symbolic step of a header). Small models: a
    symbolic factorization with each entry simplified (named functions opaque while factoring:
    trig polynomials, closed forms after), where identities can make pivots constant. Larger
    models: the factorization of a generic symmetric matrix of placeholders m_ij, which the
    kernel binds to M's entries: an unrolled numeric LDL^T in the C, O(n^3) operations."""
    n = len(model.coordinates)
    if n > SYMBOLIC_LDL_MAX:
        return None
    L, D = symbolic_ldl(derive_implicit(model).M)
    return L.applyfunc(model.explicit), [model.explicit(d) for d in D]


def _generic_ldl(n: int):
    """Unit lower L and pivots D of a generic symmetric n x n matrix of symbols M_i_j (i >= j),
    as straight-line steps: [(symbol, expr)], L entries and 1/D as symbols."""
    m = {(i, j): sp.Symbol(f"M_{i}_{j}", real=True) for i in range(n) for j in range(i + 1)}
    steps, L, invD = [], sp.eye(n), [None] * n
    D = [None] * n
    for j in range(n):
        d = m[j, j] - sum((L[j, k] ** 2 * D[k] for k in range(j)), sp.Integer(0))
        D[j] = sp.Symbol(f"D_{j}", real=True)
        steps.append((D[j], d))
        invD[j] = sp.Symbol(f"iD_{j}", real=True)
        steps.append((invD[j], 1 / D[j]))
        for i in range(j + 1, n):
            e = (m[i, j] - sum((L[i, k] * L[j, k] * D[k] for k in range(j)), sp.Integer(0))) * invD[j]
            L[i, j] = sp.Symbol(f"L_{i}_{j}", real=True)
            steps.append((L[i, j], e))
    return m, steps, L, invD


def forward_dynamics_kernel(model: Model, values: dict) -> Kernel:
    """M q'' = Q - h by a symbolic LDL^T of M (pivots simplified before folding), then CSE
    over the right-hand side and the non-constant factors, then straight-line substitution."""
    eom = derive(model)
    n = len(model.coordinates)
    if model_ldl(model) is None:
        return _numeric_ldl_kernel(model, eom, values)
    L, D = model_ldl(model)
    rhs = list(fold(eom.Q - eom.h, values))
    lower = [(i, j) for i in range(n) for j in range(i) if L[i, j] != 0]
    exprs = rhs + [fold(L[i, j], values) for i, j in lower] + [fold(1 / d, values) for d in D]
    k = cse_kernel([None] * len(exprs), exprs)
    reduced = [e for _, e in k.outputs]
    r = reduced[:n]
    Lr = sp.zeros(n, n)
    for (i, j), e in zip(lower, reduced[n: n + len(lower)]):
        Lr[i, j] = e
    invD = reduced[n + len(lower):]
    steps, qdd = ldl_substitution(Lr, invD, r)
    outputs = [(f"xdot[{i}]", sp.Symbol(f"x[{n + i}]")) for i in range(n)]
    outputs += [(f"xdot[{n + i}]", qdd[i]) for i in range(n)]
    return Kernel(k.temporaries + steps, outputs)


def lanes_function(model: Model, fd: Kernel, config, lanes: int, real: str, n: int, nu: int) -> CFunction:
    """The forward-dynamics kernel over ``lanes`` states, X[i][j] the state i of lane j."""
    P, PU = config.prefix, config.prefix.upper()
    names = {s: f"X[{i}][j]" for i, s in enumerate(model.states)}
    names.update({u: f"U[{i}][j]" for i, u in enumerate(model.inputs)})
    names.update({sp.Symbol(f"x[{i}]"): f"X[{i}][j]" for i in range(2 * n)})
    printer = CPrinter(config.scalar, names)
    kernel = Kernel(fd.temporaries, [(re.sub(r"^xdot\[(\d+)\]$", r"XD[\1][j]", t), e) for t, e in fd.outputs])
    body = render_kernel(kernel, printer, real, indent="        ", sincos=f"{P}_sincos_lane",
                          sincos_extra=", &redo[j]", ordered=True)
    return CFunction(
        f"Forward dynamics of {lanes} states at once (structure of arrays: X[i][j] is state i of lane j),\n"
        f" * the simulator's batch. The loop has no branches, so the compiler vectorises it across\n"
        f" * lanes; a lane whose angle needs the C library's sin/cos (|angle| >= 2^19 pi/2, NaN) is\n"
        f" * redone by {P}_forward_dynamics. Results are bit for bit those of {P}_forward_dynamics.",
        f"static inline void {P}_forward_dynamics_lanes(const {real} (*{PU}_RESTRICT X)[{lanes}], "
        f"const {real} (*{PU}_RESTRICT U)[{lanes}], {real} (*{PU}_RESTRICT XD)[{lanes}])",
        f"    {real} redo[{lanes}];\n"
        f"    int i, j;\n"
        f"    for (j = 0; j < {lanes}; ++j) redo[j] = 0.0;\n"
        f"    for (j = 0; j < {lanes}; ++j) {{\n{body}\n    }}\n"
        f"    for (j = 0; j < {lanes}; ++j) {{\n"
        f"        if (redo[j] != 0.0) {{\n"
        f"            {real} x[{2 * n}], u[{nu}], xdot[{2 * n}];\n"
        f"            for (i = 0; i < {2 * n}; ++i) x[i] = X[i][j];\n"
        f"            for (i = 0; i < {nu}; ++i) u[i] = U[i][j];\n"
        f"            (void){P}_forward_dynamics(x, u, xdot);\n"
        f"            for (i = 0; i < {2 * n}; ++i) XD[i][j] = xdot[i];\n"
        f"        }}\n"
        f"    }}",
        {k: v * lanes for k, v in op_counts(fd, f"{P}_sincos").items()})


def _numeric_ldl_kernel(model: Model, eom, values: dict) -> Kernel:
    """M(q) and Q - h by CSE, then an unrolled LDL^T of M and the substitutions."""
    n = len(model.coordinates)
    m, ldl_steps, L, invD = _generic_ldl(n)
    keys = sorted(m)
    exprs = list(fold(eom.Q - eom.h, values)) + [fold(eom.M[i, j], values) for i, j in keys]
    k = cse_kernel([None] * len(exprs), exprs)
    reduced = [e for _, e in k.outputs]
    bind = [(m[ij], e) for ij, e in zip(keys, reduced[n:])]
    steps, qdd = ldl_substitution(L, invD, reduced[:n])
    outputs = [(f"xdot[{i}]", sp.Symbol(f"x[{n + i}]")) for i in range(n)]
    outputs += [(f"xdot[{n + i}]", qdd[i]) for i in range(n)]
    return Kernel(k.temporaries + bind + ldl_steps + steps, outputs)


def symbol_names(model: Model, state="x", inputs="u") -> dict:
    names = {s: f"{state}[{i}]" for i, s in enumerate(model.states)}
    names.update({u: f"{inputs}[{i}]" for i, u in enumerate(model.inputs)})
    names.update({sp.Symbol(f"x[{i}]"): f"x[{i}]" for i in range(len(model.states))})
    return names


def function_name(f: CFunction) -> str:
    return f.signature.split("(")[0].split(" ")[-1]



def leg_functions(model: Model, config, values, real, sincos) -> list[CFunction]:
    """5-bar leg maps for firmware, from the same symbolic kinematics (kinematics.py)."""
    L1n, L2n = (config.parameters[n] for n in model.extras["leg"])
    leg = FiveBarLeg(sp.Float(L1n, precision=53), sp.Float(L2n, precision=53))
    th1, th2, ph, l, g, F, tau = sp.symbols("theta1 theta2 phi l gamma F tau", real=True)
    P = config.prefix
    legs = config.legs or 1
    out = []
    lit = lambda v: c_literal(v, config.scalar)
    names = {th1: "theta1", th2: "theta2", ph: "phi", l: "l", g: "gamma", F: "F", tau: "tau"}
    pr = CPrinter(config.scalar, names)

    fin = lambda *names: " || ".join(f"!isfinite({v})" for v in names)
    guarded = lambda k, pr_, outs: (render_kernel(k, pr_, real, sincos=sincos) + "\n"
                                    "    if (!isfinite(r[0]) || !isfinite(r[1])) return -1;\n"
                                    + "".join(f"    {o} = r[{i}];\n" for i, o in enumerate(outs)) + "    return 0;")
    k = cse_kernel(["r[0]", "r[1]"], list(leg.forward(th1, th2, ph)))
    half_lo, half_hi = lit(0.0), lit(np.pi)
    body = (f"    const {real} half = (theta2 - theta1) * {lit(0.5)};\n    {real} r[2];\n"
            f"    if ({fin('theta1', 'theta2', 'phi')}) return -1;\n"
            f"    if (!(half > {half_lo} && half < {half_hi})) return -1;\n" + guarded(k, pr, ["*l_out", "*gamma_out"]))
    out.append(CFunction("Leg length l (m) and angle gamma (rad, from the vertical through the hip) from motor\n"
                         " * angles theta1, theta2 (rad, clockwise from the hip-to-hip axis) and body pitch phi (rad)\n"
                         " * (paper eq. 1; eq. 2 corrected). Returns 0, or -1 (outputs untouched) unless the inputs\n"
                         " * are finite and 0 < (theta2 - theta1)/2 < pi.",
                         f"static inline int {P}_leg_from_motors({real} theta1, {real} theta2, {real} phi, "
                         f"{real} *l_out, {real} *gamma_out)", body, op_counts(k, sincos)))

    reach = (f"    {real} r[2];\n    if (!(l > {lit(L2n - L1n)} && l < {lit(L1n + L2n)})) return -1;\n")
    k = cse_kernel(["r[0]", "r[1]"], list(leg.inverse(l, g, ph)))
    out.append(CFunction("Motor angles theta[0], theta[1] (rad) from leg length l (m), leg angle gamma and pitch\n"
                         " * phi (rad) (paper eq. 3-4). Returns 0, or -1 (outputs untouched) unless L2 - L1 < l < L1 + L2\n"
                         " * and every input and output is finite.",
                         f"static inline int {P}_motors_from_leg({real} l, {real} gamma, {real} phi, {real} theta[2])",
                         reach + f"    if ({fin('gamma', 'phi')}) return -1;\n" + guarded(k, pr, ["theta[0]", "theta[1]"]),
                         dict(k.ops)))

    t1, t2 = sp.symbols("tau1 tau2", real=True)
    pr_v = CPrinter(config.scalar, {**names, t1: "tau1", t2: "tau2"})
    k = cse_kernel(["r[0]", "r[1]"], [legs * e for e in leg.virtual_inputs(t1, t2, l)])
    out.append(CFunction(f"Virtual leg force F (N) and hip torque tau (N m) delivered by per-leg motor torques\n"
                         f" * (tau1, tau2) (N m) on {legs} leg(s) in parallel at leg length l (m) (paper eq. 5-6, summed\n"
                         " * over the legs). Returns 0, or -1 (outputs untouched) outside the reach or for a non-finite\n"
                         " * input or result.",
                         f"static inline int {P}_virtual_inputs({real} l, {real} tau1, {real} tau2, {real} f_tau[2])",
                         reach + f"    if ({fin('tau1', 'tau2')}) return -1;\n" + guarded(k, pr_v, ["f_tau[0]", "f_tau[1]"]),
                         dict(k.ops)))

    k = cse_kernel(["r[0]", "r[1]"], list(leg.motor_torques(F, tau, l, legs=legs)))
    out.append(CFunction(f"Per-leg motor torques (tau1, tau2) (N m) realising the virtual F (N), tau (N m) at leg\n"
                         f" * length l (m), shared by {legs} leg(s) in parallel (inverse of paper eq. 5-6). No limit is\n"
                         " * applied here. Returns 0, or -1 (outputs untouched) outside the reach or for a non-finite\n"
                         " * input or result.",
                         f"static inline int {P}_motor_torques({real} l, {real} F, {real} tau, {real} motor_tau[2])",
                         reach + f"    if ({fin('F', 'tau')}) return -1;\n" + guarded(k, pr, ["motor_tau[0]", "motor_tau[1]"]),
                         dict(k.ops)))
    return out
