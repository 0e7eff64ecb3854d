"""Code generation: a model, its config and its LQR design -> files.

Split as in SymForce: this module gathers what to emit (kernels, constants,
provenance); ``c_printer`` prints expressions; jinja2 templates in templates/
lay out the files. Only the C backend exists so far.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import lru_cache

import jinja2
import numpy as np
import sympy as sp

from modelgen import TEMPLATES, __version__
from modelgen.codegen.c_printer import CPrinter, c_literal
from modelgen.codegen.text import c_comment
from modelgen.codegen.kernels import Kernel, cse_kernel, fold, ldl_substitution, symbolic_ldl
from modelgen.design.loop import estimator_dynamics
from modelgen.design.window import window_bounds
from modelgen.mechanics import derive, derive_implicit
from modelgen.model import Model, ddot, time_derivative

# The header's compile-time ABI: signatures, status bits and estimator layout. 2: the fault
# contract (status bits, estimator with gate and hold, int-returning lqr_control/forward_dynamics).
# 3: forward_dynamics and the ground-force functions take restrict-qualified pointers (outputs
# must not overlap inputs). 4: the estimator may read the rate gyro (<PREFIX>_HAS_GYRO: the leg
# controller step takes its rate after phi) and run a Kalman filter (its state in the estimator).
# 5: STATUS_IMPLAUSIBLE (0x100, the plausibility window), the gyro estimator's new memory
# (gyro_prev; rates of (l, gamma_est, phi_est)), a schedule's ramped setpoint (target), and
# <prefix>_estimator_state.
ABI_VERSION = 5


def model_hash(model: Model) -> str:
    """A stable hash of the model declaration (sympy's printing is canonical)."""
    parts = [model.name, repr([s.name for s in model.coordinates]), repr([u.name for u in model.inputs]),
             repr([(p.name, p.unit) for p in model.parameters])]
    parts += [sp.srepr(sp.sympify(e)) for e in (model.kinetic, model.potential, model.power, model.dissipation)]
    parts += [sp.srepr(d) for d in model.definitions]
    parts += [f"{s.name}={sp.srepr(v)}" for s, v in model.equilibrium]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


@dataclass
class CFunction:
    doc: str
    signature: str
    body: str
    ops: dict


def _sincos_pairs(kernel: Kernel) -> dict:
    """Temporaries s := sin(a), c := cos(a) of the same angle: {s: (a, s, c)}."""
    sins = {e.args[0]: sym for sym, e in kernel.temporaries if isinstance(e, sp.sin)}
    coss = {e.args[0]: sym for sym, e in kernel.temporaries if isinstance(e, sp.cos)}
    pairs = {}
    for a in sins.keys() & coss.keys():
        pairs[sins[a]] = pairs[coss[a]] = (a, sins[a], coss[a])
    return pairs


def _render_kernel(kernel: Kernel, printer: CPrinter, real: str, indent: str = "    ", sincos: str | None = None,
                   sincos_extra: str = "", ordered: bool = False) -> str:
    """C statements of ``kernel``. ``ordered``: sums and products as chains in order of their
    operands' estimated availability (c_printer), for the latency-bound forward dynamics."""
    from modelgen.codegen.c_printer import LATENCY
    lines = []
    pairs = _sincos_pairs(kernel) if sincos else {}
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


def _ops(kernel: Kernel, sincos) -> dict:
    """Operation counts, with each paired sin/cos counted as one sincos call."""
    ops = dict(kernel.ops)
    n = len({p[0] for p in _sincos_pairs(kernel).values()}) if sincos else 0
    if n:
        ops["sin"] -= n
        ops["cos"] -= n
        ops["sincos"] = n
    return ops


def _ops_text(ops) -> str:
    order = ["add", "mul", "div", "neg", "sqrt", "sincos", "sin", "cos", "acos", "pow"]
    keys = order + sorted(k for k in ops if k not in order)
    return ", ".join(f"{ops[k]} {k}" for k in keys if ops.get(k))


SYMBOLIC_LDL_MAX = 3  # coordinates; above, M(q) is factored numerically in the generated C


@lru_cache(maxsize=None)
def _ldl(model: Model):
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


def _forward_dynamics_kernel(model: Model, values: dict) -> Kernel:
    """M q'' = Q - h by a symbolic LDL^T of M (pivots simplified before folding), then CSE
    over the right-hand side and the non-constant factors, then straight-line substitution."""
    eom = derive(model)
    n = len(model.coordinates)
    if _ldl(model) is None:
        return _numeric_ldl_kernel(model, eom, values)
    L, D = _ldl(model)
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


def _lanes_function(model: Model, fd: Kernel, config, lanes: int, real: str, n: int, nu: int) -> CFunction:
    """The forward-dynamics kernel over ``lanes`` states, X[i][j] the state i of lane j."""
    import re
    P, PU = config.prefix, config.prefix.upper()
    names = {s: f"X[{i}][j]" for i, s in enumerate(model.states)}
    names.update({u: f"U[{i}][j]" for i, u in enumerate(model.inputs)})
    names.update({sp.Symbol(f"x[{i}]"): f"X[{i}][j]" for i in range(2 * n)})
    printer = CPrinter(config.scalar, names)
    kernel = Kernel(fd.temporaries, [(re.sub(r"^xdot\[(\d+)\]$", r"XD[\1][j]", t), e) for t, e in fd.outputs])
    body = _render_kernel(kernel, printer, real, indent="        ", sincos=f"{P}_sincos_lane",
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
        {k: v * lanes for k, v in _ops(fd, f"{P}_sincos").items()})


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


def _symbol_names(model: Model, state="x", inputs="u") -> dict:
    names = {s: f"{state}[{i}]" for i, s in enumerate(model.states)}
    names.update({u: f"{inputs}[{i}]" for i, u in enumerate(model.inputs)})
    names.update({sp.Symbol(f"x[{i}]"): f"x[{i}]" for i in range(len(model.states))})
    return names


def function_name(f: CFunction) -> str:
    return f.signature.split("(")[0].split(" ")[-1]


def c_header(model: Model, config, gains: np.ndarray, x_eq, u_eq, lanes: int = 0, kalman=None,
             schedule=None, loop_text: str = "not checked (a simulator's plant header)") -> tuple[str, dict]:
    """The dependency-free C99 header for ``model`` with the chosen gains, and the
    operation counts of each generated function {name: {op: count}}. ``lanes`` > 0 (a double
    header for the simulator) adds ``<prefix>_forward_dynamics_lanes``: the same forward
    dynamics over a batch of that many states in structure-of-arrays layout, branch-free so
    that the compiler vectorises across the batch, bit for bit equal to the scalar function.
    ``kalman``: the filter of a config with [estimator] kind = "kalman" (design.estimator.header_filter);
    ``schedule``: the gain table of a config with [schedule] (design.schedule.design_schedule);
    ``loop_text``: the header comment's line on the sampled closed loop it runs (design.loop)."""
    est = config.estimator
    if (est.kind == "kalman") != (kalman is not None):
        raise ValueError("c_header: a Kalman filter goes with [estimator] kind = 'kalman' and only with it")
    values = {model.symbol(k): v for k, v in config.parameters.items()}
    real = f"{config.prefix}_real"
    n, nu = len(model.coordinates), len(model.inputs)
    printer = CPrinter(config.scalar, _symbol_names(model))
    lit = lambda v: c_literal(v, config.scalar)
    P = config.prefix
    funcs = []
    sincos = f"{P}_sincos"

    fd = _forward_dynamics_kernel(model, values)
    PU = P.upper()
    R = f"{PU}_RESTRICT"
    funcs.append(CFunction(
        "Forward dynamics x' = f(x, u): M(q) q'' = Q(q, u) - h(q, q') solved by a straight-line LDL^T.\n"
        f" * x: absolute state, u: absolute input (SI). Returns {PU}_STATUS_OK, INPUT_NONFINITE if x or u\n"
        " * holds a NaN or infinity, or NUMERIC_FAULT if the result is not finite (e.g. where M is\n"
        " * singular); xdot then holds the IEEE results (NaN/inf propagated), never stale values.\n"
        f" * x[{2 * n}], u[{nu}], xdot[{2 * n}]; xdot must not overlap x or u (restrict).",
        f"static inline int {P}_forward_dynamics(const {real} *{R} x, const {real} *{R} u, {real} *{R} xdot)",
        _render_kernel(fd, printer, real, sincos=sincos, ordered=True)
        + f"\n    if (!{P}_all_finite(x, {2 * n}) || !{P}_all_finite(u, {nu})) return {PU}_STATUS_INPUT_NONFINITE;"
        + f"\n    return {P}_all_finite(xdot, {2 * n}) ? {PU}_STATUS_OK : {PU}_STATUS_NUMERIC_FAULT;",
        _ops(fd, sincos)))

    if lanes:
        if config.scalar != "double":
            raise ValueError("the batched forward dynamics is generated for the double plant only")
        funcs.append(_lanes_function(model, fd, config, lanes, real, n, nu))

    e_expr = cse_kernel([None], [fold(model.energy, values)])
    body = _render_kernel(Kernel(e_expr.temporaries, []), printer, real, sincos=sincos)
    body += ("\n" if body else "") + f"    return {printer.doprint(e_expr.outputs[0][1])};"
    funcs.append(CFunction("Total energy T + U (J): conserved with zero input and no damping.\n"
                           " * x: absolute state (SI); a non-finite x gives a non-finite energy.",
                           f"static inline {real} {P}_energy(const {real} x[{2 * n}])", body, _ops(e_expr, sincos)))

    if model.com is not None and model.total_mass is not None and model.gravity is not None:
        acc = [time_derivative(c, model.coordinates, order=2) for c in model.com]
        grf = [model.explicit(model.total_mass * acc[0]), model.explicit(model.total_mass * (acc[1] + model.gravity))]
        k = cse_kernel(["grf[0]", "grf[1]"], [fold(e, values) for e in grf])
        gp = CPrinter(config.scalar, {**_symbol_names(model),
                                      **{ddot(q): f"xdot[{n + i}]" for i, q in enumerate(model.coordinates)}})
        funcs.append(CFunction(
            "Ground reaction force at the toe (N) from a state and its derivative (as forward_dynamics\n"
            " * gives it): Newton on the whole system, GRF = M (a_com + g), M the total mass. Lets a\n"
            " * simulator reuse the derivative it already has (its RK4 stage) instead of a second solve.\n"
            f" * x[{2 * n}], xdot[{2 * n}], grf[2]; grf must not overlap x or xdot.",
            f"static inline void {P}_ground_reaction_force_from(const {real} *{R} x, const {real} *{R} xdot, "
            f"{real} *{R} grf)", _render_kernel(k, gp, real, sincos=sincos), _ops(k, sincos)))
        funcs.append(CFunction(
            "Ground reaction force at the toe (N): GRF = M (a_com + g), M the total mass.\n"
            " * The toe lifts off when grf[1] <= 0 and slips when |grf[0]| > mu grf[1].\n"
            " * x, u as for forward_dynamics, grf[2] not overlapping them; non-finite values propagate\n"
            " * (IEEE) to grf.",
            f"static inline void {P}_ground_reaction_force(const {real} *{R} x, const {real} *{R} u, {real} *{R} grf)",
            f"    {real} xdot[{2 * n}];\n    {P}_forward_dynamics(x, u, xdot);\n    {P}_ground_reaction_force_from(x, xdot, grf);",
            {key: _ops(fd, sincos).get(key, 0) + _ops(k, sincos).get(key, 0)
             for key in set(_ops(fd, sincos)) | set(_ops(k, sincos))}))

    leg = _leg_functions(model, config, values, real, sincos) if model.extras.get("leg") else []

    params = [(p.name, lit(config.parameters[p.name]), c_comment(p.unit), c_comment(p.description))
              for p in model.parameters]
    from modelgen.codegen.selftest import self_test_source
    from modelgen.config import Safety, measured_inputs, step_outputs
    is_leg = bool(model.extras.get("leg"))
    outs = step_outputs(model)
    safety = config.safety or Safety(None, 0, np.zeros(len(outs)), None)
    fmt = lambda v: ", ".join(f"{x:g}" for x in v)
    enc = config.encoder
    leg_doc = {}
    if is_leg:
        from modelgen.kinematics import FiveBarLeg
        L1n, L2n = (config.parameters[k] for k in model.extras["leg"])
        l_eq = float(x_eq[0])
        M = np.array([np.ravel(FiveBarLeg(L1n, L2n).motor_torques_numeric(F, t, l_eq, legs=1))
                      for F, t in ((1.0, 0.0), (0.0, 1.0))]).T
        leg_doc = dict(k_delta=f"{-1.0 / (2 * M[0, 0]):.6g}", delta_text=f"{l_eq:g}")
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)), undefined=jinja2.StrictUndefined,
                             trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True)
    env.filters["comment"] = c_comment
    text = env.get_template("c_header.h.j2").render(
        P=P, PU=P.upper(), real=real, scalar=config.scalar, version=__version__, model=model,
        model_hash=model_hash(model), config=config, n=n, nx=2 * n, nu=nu, params=params,
        states=[s.name for s in model.states], inputs=[u.name for u in model.inputs],
        x_eq=[lit(v) for v in x_eq], u_eq=[lit(v) for v in u_eq],
        u_min=[lit(v) for v in config.u_min], u_max=[lit(v) for v in config.u_max],
        K=[[lit(v) for v in row] for row in gains], dt=lit(config.dt), rate=lit(config.rate_hz),
        Q=_matrix_text(config.Q), R=_matrix_text(config.R), funcs=funcs, leg=leg, ops_text=_ops_text,
        param_text=", ".join(f"{p.name} = {config.parameters[p.name]!r} {c_comment(p.unit)}" for p in model.parameters),
        function_name=function_name, zero=lit(0.0), uses_sincos=any("sincos" in f.ops for f in funcs + leg),
        alpha=lit(estimator_dynamics(model, config, gains, x_eq, u_eq).alpha),
        motor_limit=config.motor_torque_limit, motor_limit_lit=lit(config.motor_torque_limit or 1e30),
        abi=ABI_VERSION, rate_int=config.rate_int, lanes=lanes, encoder=enc, fabs="fabsf" if config.scalar == "float" else "fabs",
        encoder_rows=[(c, d, lit(a)) for c, d, a in zip(enc.zero_count, enc.direction, enc.zero_angle)] if enc else [],
        encoder_lsb=lit(2 * np.pi / enc.counts_per_rev) if enc else "",
        u_safe=[lit(v) for v in (np.zeros(nu) if is_leg else safety.safe_output)],
        meas=measured_inputs(model), outs=outs, coords=[q.name for q in model.coordinates], n_out=len(outs),
        max_step=[lit(v * config.dt) for v in safety.max_rate] if safety.max_rate is not None else None,
        max_rate_text=fmt(safety.max_rate) if safety.max_rate is not None else "",
        hold_ticks=safety.hold_ticks, safe_out=[lit(v) for v in safety.safe_output],
        slew_step=[lit(v * config.dt) for v in safety.slew_rate] if safety.slew_rate is not None else None,
        slew_text=fmt(safety.slew_rate) if safety.slew_rate is not None else "",
        self_test=self_test_source(model, config, gains, x_eq, u_eq, kalman, schedule), **leg_doc,
        loop_text=loop_text, half_dt=lit(0.5 * config.dt), **_window_context(model, config, x_eq, safety, lit),
        **_estimator_context(model, config, kalman, lit, safety, gains, x_eq, u_eq),
        **_schedule_context(config, schedule, lit))
    return text, {function_name(f): {k: v for k, v in sorted(f.ops.items()) if v} for f in funcs + leg}


def _estimator_context(model, config, kalman, lit, safety, gains, x_eq, u_eq) -> dict:
    est = config.estimator
    gyro = est.kind != "differences"
    out = dict(gyro=gyro, kalman=kalman is not None,  # the gyro reads phi': phi's max_rate bounds it
               gyro_max=lit(safety.max_rate[2]) if gyro and safety.max_rate is not None else "")
    if est.kind == "gyro":
        b = estimator_dynamics(model, config, gains, x_eq, u_eq).pitch_b
        out.update(pitch_b=lit(b), pitch_1mb=lit(1 - b))
    if kalman is not None:
        rows = lambda a: [[lit(v) for v in row] for row in np.asarray(a, float)]
        out.update(kf_n=kalman.Ad.shape[0], kf_ny=kalman.C.shape[0], kf_Ad=rows(kalman.Ad), kf_Bd=rows(kalman.Bd),
                   kf_C=rows(kalman.C), kf_L=rows(kalman.L),
                   kalman_text=", ".join(f"{v:g}" for v in est.process_noise) + " m/s^2 or rad/s^2")
    return out


def _window_context(model, config, x_eq, safety, lit) -> dict:
    from modelgen.config import measured_inputs
    b = window_bounds(model, config, x_eq, safety)
    if b is None:
        return dict(window_lo=None, window_hi=None, window_text="")
    names = measured_inputs(model)
    return dict(window_lo=[lit(v) for v in b[0]], window_hi=[lit(v) for v in b[1]],
                window_text=", ".join(f"{k} +-{w:g}" for k, w in zip(names, safety.window)) + " about upright")


def _schedule_context(config, schedule, lit) -> dict:
    if (config.schedule is None) != (schedule is None):
        raise ValueError("c_header: a gain schedule goes with a [schedule] table and only with it")
    if schedule is None:
        return dict(schedule=None)
    return dict(schedule=dict(
        name=schedule.parameter, n=len(schedule.values), grid=[lit(v) for v in schedule.values],
        K=[[[lit(v) for v in row] for row in K] for K in schedule.K], x_eq=[[lit(v) for v in x] for x in schedule.x_eq],
        u_eq=[[lit(v) for v in u] for u in schedule.u_eq], nominal=lit(config.parameters[schedule.parameter]),
        range_text=f"[{schedule.values[0]:g}, {schedule.values[-1]:g}]", checks=config.schedule.checks_between,
        setpoint_step=lit(schedule.max_rate * config.dt), max_rate_text=f"{schedule.max_rate:.6g}",
        worst=f"{schedule.worst[1]:.6f}"))


def _matrix_text(M: np.ndarray) -> str:
    if np.count_nonzero(M - np.diag(np.diag(M))) == 0:
        return "diag(" + ", ".join(repr(float(v)) for v in np.diag(M)) + ")"
    return "[" + "; ".join(", ".join(repr(float(v)) for v in row) for row in M) + "]"


def _leg_functions(model: Model, config, values, real, sincos) -> list[CFunction]:
    """5-bar leg maps for firmware, from the same symbolic kinematics (kinematics.py)."""
    from modelgen.kinematics import FiveBarLeg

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
    guarded = lambda k, pr_, outs: (_render_kernel(k, pr_, real, sincos=sincos) + "\n"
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
                         f"{real} *l_out, {real} *gamma_out)", body, _ops(k, sincos)))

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
