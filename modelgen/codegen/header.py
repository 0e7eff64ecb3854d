"""The controller header: a ControllerDesign (design.controller) rendered through
templates/c_header.h.j2, with the dynamics' functions (functions) and the self-test (selftest)."""
from __future__ import annotations

import jinja2
import numpy as np

from modelgen.about import TEMPLATES, __version__
from modelgen.codegen.c_printer import CPrinter, c_literal
from modelgen.codegen.functions import (CFunction, Kernel, cse_kernel, fold, forward_dynamics_kernel, function_name,
                                        lanes_function, leg_functions, op_counts, ops_text, render_kernel, symbol_names)
from modelgen.codegen.selftest import self_test_source
from modelgen.codegen.text import c_comment
from modelgen.config import measured_inputs, step_outputs
from modelgen.design.library_table import REST_TICKS_MAX, SEED_ALPHA, SEED_QUIET, SEED_TEST_FROM, keep_level
from modelgen.symbolic.kinematics import FiveBarLeg
from modelgen.symbolic.model import ddot, model_hash, time_derivative  # noqa: F401 (model_hash re-exported)

# The header's compile-time ABI: signatures, status bits and estimator layout. 2: the fault
# contract (status bits, estimator with gate and hold, int-returning lqr_control/forward_dynamics).
# 3: forward_dynamics and the ground-force functions take restrict-qualified pointers (outputs
# must not overlap inputs). 4: the estimator may read the rate gyro (<PREFIX>_HAS_GYRO: the leg
# controller step takes its rate after phi) and run a Kalman filter (its state in the estimator).
# 5: STATUS_IMPLAUSIBLE (0x100, the plausibility window), the gyro estimator's new memory
# (gyro_prev; rates of (l, gamma_est, phi_est)), a schedule's ramped setpoint (target), and
# <prefix>_estimator_state. 6: STATUS_CONTACT_LIMITED (0x200) and STATUS_CONTACT_LOST (0x400) with
# <prefix>_keep_contact, in a header built with [contact]. 7: the Kalman filter's transient gains
# (the estimator's kf_ticks). 8: a [library] header's STATUS_LIBRARY_TRACKING (0x800) and
# STATUS_LIBRARY_NONE (0x1000), the estimator's lib_code and lib_tick. 9: the seed's test in a
# [library] header with a Kalman filter (the estimator's seed_ss and seed_n). 10: the rest seed
# (<prefix>_estimator_rest; the estimator's rest_q, rest_n and rest_seeded). 11: with a gyro the
# rest seed also takes the gyro's bias from its mean reading at rest (the estimator's rest_b); a
# [library] header's LQR band ([library] lqr_keep; the estimator's lqr_inside).
ABI_VERSION = 11


def c_header(design, lanes: int = 0) -> tuple[str, dict]:
    """The dependency-free C99 header of ``design`` (design.controller.ControllerDesign), and
    the operation counts of each generated function {name: {op: count}}. ``lanes`` > 0 (a double
    header for the simulator) adds ``<prefix>_forward_dynamics_lanes``: the same forward
    dynamics over a batch of that many states in structure-of-arrays layout, branch-free so
    that the compiler vectorises across the batch, bit for bit equal to the scalar function."""
    model, config, gains, x_eq, u_eq = design.model, design.config, design.gains, design.x_eq, design.u_eq
    kalman, schedule, safety = design.kalman, design.schedule, design.safety
    est = config.estimator
    if (est.kind == "kalman") != (kalman is not None):
        raise ValueError("c_header: a Kalman filter goes with [estimator] kind = 'kalman' and only with it")
    values = {model.symbol(k): v for k, v in config.parameters.items()}
    real = f"{config.prefix}_real"
    n, nu = len(model.coordinates), len(model.inputs)
    printer = CPrinter(config.scalar, symbol_names(model))
    lit = lambda v: c_literal(v, config.scalar)
    P = config.prefix
    funcs = []
    sincos = f"{P}_sincos"

    fd = forward_dynamics_kernel(model, values)
    PU = P.upper()
    R = f"{PU}_RESTRICT"
    funcs.append(CFunction(
        "Forward dynamics x' = f(x, u): M(q) q'' = Q(q, u) - h(q, q') solved by a straight-line LDL^T.\n"
        f" * x: absolute state, u: absolute input (SI). Returns {PU}_STATUS_OK, INPUT_NONFINITE if x or u\n"
        " * holds a NaN or infinity, or NUMERIC_FAULT if the result is not finite (e.g. where M is\n"
        " * singular); xdot then holds the IEEE results (NaN/inf propagated), never stale values.\n"
        f" * x[{2 * n}], u[{nu}], xdot[{2 * n}]; xdot must not overlap x or u (restrict).",
        f"static inline int {P}_forward_dynamics(const {real} *{R} x, const {real} *{R} u, {real} *{R} xdot)",
        render_kernel(fd, printer, real, sincos=sincos, ordered=True)
        + f"\n    if (!{P}_all_finite(x, {2 * n}) || !{P}_all_finite(u, {nu})) return {PU}_STATUS_INPUT_NONFINITE;"
        + f"\n    return {P}_all_finite(xdot, {2 * n}) ? {PU}_STATUS_OK : {PU}_STATUS_NUMERIC_FAULT;",
        op_counts(fd, sincos)))

    if lanes:
        if config.scalar != "double":
            raise ValueError("the batched forward dynamics is generated for the double plant only")
        funcs.append(lanes_function(model, fd, config, lanes, real, n, nu))

    e_expr = cse_kernel([None], [fold(model.energy, values)])
    body = render_kernel(Kernel(e_expr.temporaries, []), printer, real, sincos=sincos)
    body += ("\n" if body else "") + f"    return {printer.doprint(e_expr.outputs[0][1])};"
    funcs.append(CFunction("Total energy T + U (J): conserved with zero input and no damping.\n"
                           " * x: absolute state (SI); a non-finite x gives a non-finite energy.",
                           f"static inline {real} {P}_energy(const {real} x[{2 * n}])", body, op_counts(e_expr, sincos)))

    if model.com is not None and model.total_mass is not None and model.gravity is not None:
        acc = [time_derivative(c, model.coordinates, order=2) for c in model.com]
        grf = [model.explicit(model.total_mass * acc[0]), model.explicit(model.total_mass * (acc[1] + model.gravity))]
        k = cse_kernel(["grf[0]", "grf[1]"], [fold(e, values) for e in grf])
        gp = CPrinter(config.scalar, {**symbol_names(model),
                                      **{ddot(q): f"xdot[{n + i}]" for i, q in enumerate(model.coordinates)}})
        funcs.append(CFunction(
            "Ground reaction force at the toe (N) from a state and its derivative (as forward_dynamics\n"
            " * gives it): Newton on the whole system, GRF = M (a_com + g), M the total mass. Lets a\n"
            " * simulator reuse the derivative it already has (its RK4 stage) instead of a second solve.\n"
            f" * x[{2 * n}], xdot[{2 * n}], grf[2]; grf must not overlap x or xdot.",
            f"static inline void {P}_ground_reaction_force_from(const {real} *{R} x, const {real} *{R} xdot, "
            f"{real} *{R} grf)", render_kernel(k, gp, real, sincos=sincos), op_counts(k, sincos)))
        funcs.append(CFunction(
            "Ground reaction force at the toe (N): GRF = M (a_com + g), M the total mass.\n"
            " * The toe lifts off when grf[1] <= 0 and slips when |grf[0]| > mu grf[1].\n"
            " * x, u as for forward_dynamics, grf[2] not overlapping them; non-finite values propagate\n"
            " * (IEEE) to grf.",
            f"static inline void {P}_ground_reaction_force(const {real} *{R} x, const {real} *{R} u, {real} *{R} grf)",
            f"    {real} xdot[{2 * n}];\n    {P}_forward_dynamics(x, u, xdot);\n    {P}_ground_reaction_force_from(x, xdot, grf);",
            {key: op_counts(fd, sincos).get(key, 0) + op_counts(k, sincos).get(key, 0)
             for key in set(op_counts(fd, sincos)) | set(op_counts(k, sincos))}))

    leg = leg_functions(model, config, values, real, sincos) if model.extras.get("leg") else []

    params = [(p.name, lit(config.parameters[p.name]), c_comment(p.unit), c_comment(p.description))
              for p in model.parameters]
    is_leg = bool(model.extras.get("leg"))
    outs = step_outputs(model)
    fmt = lambda v: ", ".join(f"{x:g}" for x in v)
    enc = config.encoder
    leg_doc = {}
    if is_leg:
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
        Q=_matrix_text(config.Q), R=_matrix_text(config.R), funcs=funcs, leg=leg, ops_text=ops_text,
        param_text=", ".join(f"{p.name} = {config.parameters[p.name]!r} {c_comment(p.unit)}" for p in model.parameters),
        function_name=function_name, zero=lit(0.0), uses_sincos=any("sincos" in f.ops for f in funcs + leg),
        alpha=lit(design.estimator.alpha),
        motor_limit=config.motor_torque_limit, motor_limit_lit=lit(config.motor_torque_limit or 1e30),
        abi=ABI_VERSION, rate_int=config.rate_int, lanes=lanes, encoder=enc, fabs="fabsf" if config.scalar == "float" else "fabs",
        encoder_rows=[(c, d, lit(a)) for c, d, a in zip(enc.zero_count, enc.direction, enc.zero_angle)] if enc else [],
        encoder_lsb=lit(2 * np.pi / enc.counts_per_rev) if enc else "",
        u_safe=[lit(v) for v in (np.zeros(nu) if is_leg else safety.safe_output)],
        meas=measured_inputs(model), outs=outs, coords=[q.name for q in model.coordinates], n_out=len(outs),
        max_step=[lit(v * config.dt) for v in safety.max_rate] if safety.max_rate is not None else None,
        max_rate_text=fmt(safety.max_rate) if safety.max_rate is not None else "",
        gate_noise=[lit(v) for v in design.gate_noise] if design.gate_noise is not None else None,
        gate_noise_text=fmt(design.gate_noise) if design.gate_noise is not None else "",
        gate_sigmas=f"{safety.gate_sigmas:g}",
        hold_ticks=safety.hold_ticks, safe_out=[lit(v) for v in safety.safe_output],
        slew_step=[lit(v * config.dt) for v in safety.slew_rate] if safety.slew_rate is not None else None,
        slew_text=fmt(safety.slew_rate) if safety.slew_rate is not None else "",
        self_test=self_test_source(design), **leg_doc,
        loop_text=design.loop_text, half_dt=lit(0.5 * config.dt), **_window_context(model, design, lit),
        **_estimator_context(design, lit),
        **_schedule_context(config, schedule, lit), **_contact_context(design, lit), **_library_context(design, lit))
    return text, {function_name(f): {k: v for k, v in sorted(f.ops.items()) if v} for f in funcs + leg}


def _contact_context(design, lit) -> dict:
    c = design.contact
    if c is None:
        return {"contact": False}
    double = design.config.scalar == "double"
    return {"contact": True, "contact_mu": f"{c.mu:g}", "contact_margin": f"{c.margin:g}",
            "contact_mu_text": f"{c.mu - c.margin:g}", "contact_floor_text": f"{c.floor:g}",
            "contact_mu_lit": lit(c.mu - c.margin), "contact_floor_lit": lit(c.floor), "one": lit(1.0),
            # inside the polygon to rounding: relative 1e-9 in double, 1e-5 in float
            "contact_tol": lit(1e-9 if double else 1e-5), "contact_det": lit(1e-12 if double else 1e-7)}


def _library_context(design, lit) -> dict:
    t = design.library
    if t is None:
        return {"library": False, "lib_seed": False, "lib_rest": False}
    if design.contact is None:
        raise ValueError("c_header: a trajectory library goes with [contact]")
    vec = lambda a: ", ".join(lit(v) for v in np.ravel(a))
    nest = lambda a: ",\n".join("    { " + ", ".join("{ " + vec(row) + " }" for row in m) + " }" for m in a)
    nest3 = lambda a: ",\n".join("    { " + ", ".join("{ " + ", ".join("{ " + vec(r) + " }" for r in row) + " }"
                                                    for row in m) + " }" for m in a)
    E = t.entries
    st = t.settings
    out = dict(library=True, lib_seed=design.library_seed is not None, lib_E=len(E), lib_ticks=t.ticks, lib_knot=t.knot_ticks, lib_tau_ticks=t.tau_ticks,
               lib_knots=t.knots, lib_intervals=t.ticks // t.tau_ticks, lib_file=design.config.library.file,
               lib_sources=", ".join(f"({r:g}, {d:g})" for r, d in (e.source for e in E)),
               lib_plan_text=(f"{st['plan_torque_limit']:g} N m per motor, mu {st['plan_mu']:g}, normal force "
                              f">= {st['plan_normal_floor']:g} N, {1000 * st['plan_reach_margin']:g} mm inside the "
                              f"5-bar's reach, {st['horizon']:g} s"
                              + (f", for a body of m x {st['plan_mass_factor']:g}" if "plan_mass_factor" in st else "")
                              + (f", the body within {st['plan_max_pitch']:g} deg of upright" if "plan_max_pitch" in st else "")),
               lib_samples=E[0].samples, lib_bytes=4 * t.floats,
               lib_x_ss=vec(t.x_ss), lib_P=", ".join("{ " + vec(r) + " }" for r in t.P), lib_lqr_rho=lit(t.lqr_rho),
               lib_lqr_keep=lit(keep_level(t, design.config.library.lqr_keep)), lib_keep_text=f"{design.config.library.lqr_keep:g}",
               lib_level_text=f"{t.level:.6g}",
               lib_rho=vec([e.rho for e in E]), lib_rank=", ".join(str(t.rank(e)) for e in range(len(E))),
               lib_select=design.config.library.select,
               lib_select_text="all equal: the deepest funnel" if not t.ranks else "the smaller planned error first",
               lib_U=nest(t.factors), lib_x=nest([e.x for e in E]),
               lib_K=nest3([e.K for e in E]), lib_tau=nest([e.tau for e in E]), lib_mirror=t.mirror is not None)
    w = design.library_seed
    if w is not None:
        out.update(lib_seed_ticks=w.ticks, lib_quiet_ticks=w.quiet_ticks, lib_test_from=SEED_TEST_FROM,
                   lib_quiet_n=len(w.quiet_ss), lib_quiet_ss=vec(w.quiet_ss), lib_quiet_text=f"{SEED_QUIET:g}",
                   lib_alpha_text=f"{SEED_ALPHA:g}", lib_rest=w.rest_ticks > 0, lib_rest_ticks=w.rest_ticks,
                   lib_rest_window=REST_TICKS_MAX)
    else:
        out["lib_rest"] = False
    if t.mirror is not None:
        sign, off, P = t.mirror
        out.update(lib_mirror_sign=vec(sign), lib_mirror_offset=vec(off), lib_mirror_P=", ".join("{ " + vec(r) + " }" for r in P),
                   lib_mirror_text="x -> s x + c, torques -> P torques: the model's proven mirror, design.mirror")
    return out


def _estimator_context(design, lit) -> dict:
    config, kalman, safety = design.config, design.kalman, design.safety
    est = config.estimator
    gyro = est.kind != "differences"
    out = dict(gyro=gyro, kalman=kalman is not None,  # the gyro reads phi': phi's max_rate bounds it
               gyro_max=lit(safety.max_rate[2]) if gyro and safety.max_rate is not None else "")
    if est.kind == "gyro":
        b = design.estimator.pitch_b
        out.update(pitch_b=lit(b), pitch_1mb=lit(1 - b))
    if kalman is not None:
        rows = lambda a: [[lit(v) for v in row] for row in np.asarray(a, float)]
        out.update(kf_nonlinear=est.predict == "nonlinear", sixth_dt=lit(design.config.dt / 6), two=lit(2.0),
                   kf_n=kalman.Ad.shape[0], kf_ny=kalman.C.shape[0], kf_Ad=rows(kalman.Ad), kf_Bd=rows(kalman.Bd),
                   kf_C=rows(kalman.C), kf_L=rows(kalman.L), kf_m=len(kalman.L_ticks),
                   kf_ticks=[str(int(k)) for k in kalman.L_ticks], kf_end=int(kalman.L_ticks[-1]),
                   kf_table=[rows(g) for g in kalman.L_table],
                   kalman_text=", ".join(f"{v:g}" for v in est.process_noise) + " m/s^2 or rad/s^2")
    return out


def _window_context(model, design, lit) -> dict:
    b, safety = design.window, design.safety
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
