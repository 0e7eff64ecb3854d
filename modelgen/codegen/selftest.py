"""``<prefix>_self_test()``: known-answer vectors computed at build time by the Python
references (CasADi forward dynamics, sympy energy, the 5-bar maps, the controller-step
reference), emitted into the header so that firmware can check at boot that the compiled
code, its flags and its flash image compute what modelgen computed."""
from __future__ import annotations

import numpy as np
import sympy as sp

from modelgen.codegen.c_printer import c_literal
from modelgen.codegen.functions import model_ldl
from modelgen.codegen.reference import STATUS, ControllerStep, S, StepDesign, lqr_control, motor_map
from modelgen.design.library_table import SEED_TEST_FROM
from modelgen.symbolic.mechanics import derive

# Agreement bound of the self-test and of the header tests, relative to the size of the summed
# terms (see each check). Measured (tests/test_c_header.py::test_float_error_bound_is_measured):
# the largest float error over 10^4 states per function and model is written beside it; the
# bound is at most 10x that, so a constant printed to 4 significant digits fails.
SELF_TEST_BOUND = {"float": 1e-5, "double": 5e-14}
# Models whose M(q) is factored numerically in the C (codegen.SYMBOLIC_LDL_MAX): the forward
# dynamics' rounding grows with the condition number of M, as a backward-stable solve's does
# (the CasADi reference's too). Measured |error| / (max|ref| cond(M)) at 300 states per model,
# cart_pendulum_3 ... 12: at most 4.1e-15 (double), 4.0e-9 (float); these are 12x that.
PER_CONDITION_BOUND = {"float": 5e-8, "double": 5e-14}


def output_scale(d: StepDesign, x) -> float:
    """Size of the summed terms behind a command at state x: the floating-point error of the
    dot product u_eq - K (x - x_eq) is relative to it (then mapped to the motors)."""
    if x is None:
        return 0.0
    s_u = np.abs(d.u_eq) + np.abs(d.K) @ (np.abs(x) + np.abs(d.x_eq))
    if d.leg is not None:
        s_u = np.abs(motor_map(d, x[0])) @ s_u
    return float(np.max(s_u))


def _lit(v, scalar):
    return f"({'float' if scalar == 'float' else 'double'})NAN" if np.isnan(v) else c_literal(v, scalar)


class _Emitter:
    def __init__(self, P, real, scalar):
        self.P, self.real, self.scalar, self.lines, self.check = P, real, scalar, [], 0

    def arr(self, name, values):
        vals = ", ".join(_lit(v, self.scalar) for v in np.ravel(values))
        return f"static const {self.real} {name}[{len(np.ravel(values))}] = {{ {vals} }};"

    def start(self) -> int:
        """Number the next check (its body's returns name it)."""
        self.check += 1
        return self.check

    def status(self, bits: int) -> str:
        names = [f"{self.P.upper()}_STATUS_{k}" for k, v in STATUS.items() if v and bits & v]
        return " | ".join(names) or f"{self.P.upper()}_STATUS_OK"

    def block(self, comment, body: list[str]):
        self.lines.append(f"    {{   /* check {self.check}: {comment} */")
        self.lines += [f"        {b}" for b in body]
        self.lines.append("    }")

    def close(self, got, want, n, scale):
        return (f"if (!{self.P}_self_test_close({got}, {want}, {n}, {_lit(scale, self.scalar)})) "
                f"return {self.check};")


def _rounded(v, scalar):
    v = np.asarray(v, float)
    return v.astype(np.float32).astype(float) if scalar == "float" else v


def self_test_source(design) -> str:
    """The body of <prefix>_self_test for ``design`` (design.controller.ControllerDesign)."""
    model, config, x_eq, u_eq, schedule = design.model, design.config, design.x_eq, design.u_eq, design.schedule
    P, scalar = config.prefix, config.scalar
    real, PU = f"{P}_real", P.upper()
    n = len(model.coordinates)
    nx = 2 * n
    is_leg = bool(model.extras.get("leg"))
    d = StepDesign.from_design(design)
    rnd = lambda v: _rounded(v, scalar)
    e = _Emitter(P, real, scalar)
    rng = np.random.default_rng(20160417)  # fixed: the vectors are part of the generated file
    x_eq, u_eq = np.asarray(x_eq, float), np.asarray(u_eq, float)

    def state(spread_q, spread_v):
        x = x_eq.copy()
        x[:n] += rng.uniform(-spread_q, spread_q, n)
        x[n:] += rng.normal(0, spread_v, n)
        if is_leg:  # leg length within 30 % of its distance to the ends of the reach
            L1, L2 = d.leg._values()
            x[0] = x_eq[0] + rng.uniform(-0.3, 0.3) * min(x_eq[0] - (L2 - L1), L1 + L2 - x_eq[0])
        return rnd(x)

    # the reference: sympy's M, Q - h, T and U as numpy code, q'' by LAPACK (not the C's LDL^T)
    eom = derive(model)
    pvals = [config.parameters[q.name] for q in model.parameters]
    ref_of = sp.lambdify([list(model.states), list(model.inputs), list(model.parameter_symbols)],
                         [eom.M, eom.Q - eom.h, model.explicit(model.kinetic), model.explicit(model.potential)],
                         "numpy", cse=True)
    numeric_ldl = model_ldl(model) is None
    for k in range(2):
        x = state(0.3, 1.0)
        u = rnd(rng.uniform(config.u_min, config.u_max))
        M, rhs = (np.array(v, dtype=float) for v in ref_of(list(x), list(u), pvals)[:2])
        ref = np.concatenate([x[n:], np.linalg.solve(M, rhs.ravel())])
        widen = 1.0
        if numeric_ldl:
            widen = max(1.0, PER_CONDITION_BOUND[scalar] * np.linalg.cond(M) / SELF_TEST_BOUND[scalar])
        e.start()
        e.block(f"forward_dynamics at a random state {k + 1}",
                [e.arr("x", x), e.arr("u", u), e.arr("want", ref), f"{real} got[{nx}];",
                 f"if ({P}_forward_dynamics(x, u, got) != {PU}_STATUS_OK) return {e.check};",
                 e.close("got", "want", nx, widen * np.max(np.abs(ref)))])

    energy_of = lambda x: [float(v) for v in ref_of(list(x), [0.0] * len(model.inputs), pvals)[2:]]
    x = state(0.3, 1.0)
    t_, u_ = energy_of(x)
    e.start()
    e.block("energy", [e.arr("x", x), e.arr("want", [t_ + u_]), f"const {real} got = {P}_energy(x);",
                       e.close("&got", "want", 1, abs(t_) + abs(u_))])

    for what, spread in (("unsaturated", 1e-3), ("saturated", 0.3)):
        found = None
        for attempt in range(60):  # shrink (unsaturated) or grow (saturated) the spread until it fits
            x = state(spread, spread)
            u, st = lqr_control(d, x)
            acc = d.u_eq - d.K @ (x - d.x_eq)
            margin = np.min(np.minimum(np.abs(acc - d.u_min), np.abs(acc - d.u_max)) / (np.abs(acc) + 1))
            if (st == 0) == (what == "unsaturated") and margin > 1e-3 and np.all(np.isfinite(x)):
                found = x, u, st
                break
            spread = spread / 2 if what == "unsaturated" else spread * 2
        if found is None:  # e.g. limits no state near the equilibrium reaches
            e.lines.append(f"    /* lqr_control, {what}: no such state found near the equilibrium; not checked */")
            continue
        x, u, st = found
        scale = float(np.max(np.abs(d.u_eq) + np.abs(d.K) @ (np.abs(x) + np.abs(d.x_eq))))
        e.start()
        e.block(f"lqr_control, {what}", [e.arr("x", x), e.arr("want", u), f"{real} got[{len(u)}];",
                                        f"if ({P}_lqr_control(x, got) != ({e.status(st)})) return {e.check};",
                                        e.close("got", "want", len(u), scale)])

    if is_leg:
        L1, L2 = d.leg._values()
        x = state(0.3, 1.0)
        th = rnd(np.ravel(d.leg.inverse_numeric(x[0], x[1], x[2])))
        lg = np.ravel(d.leg.forward_numeric(th[0], th[1], x[2]))
        e.start()
        e.block("leg_from_motors", [e.arr("m", [th[0], th[1], x[2]]), e.arr("want", lg), f"{real} got[2];",
                                    f"if ({P}_leg_from_motors(m[0], m[1], m[2], &got[0], &got[1]) != 0) "
                                    f"return {e.check};",
                                    e.close("got", "want", 2, max(L1 + L2, abs(x[2]) + abs(th[0] + th[1]) / 2 + np.pi / 2))])
        F, tau = rnd(rng.uniform(config.u_min, config.u_max))
        M = motor_map(d, x[0])
        ref = M @ [F, tau]
        e.start()
        e.block("motor_torques", [e.arr("in", [x[0], F, tau]), e.arr("want", ref), f"{real} got[2];",
                                  f"if ({P}_motor_torques(in[0], in[1], in[2], got) != 0) return {e.check};",
                                  e.close("got", "want", 2, float(np.max(np.abs(M) @ np.abs([F, tau]))))])

    if schedule is not None:  # the interpolation a third of the way into the first interval
        v = schedule.values
        value = float(rnd([v[0] + (v[1] - v[0]) / 3])[0])
        K_at, x_at, u_at = schedule.at(value)
        want = np.r_[K_at.ravel(), x_at, u_at]
        scale = float(np.max(np.abs(np.r_[schedule.K.ravel(), schedule.x_eq.ravel(), schedule.u_eq.ravel()])))
        nk = K_at.size
        e.start()
        e.block("schedule_at", [e.arr("want", want), f"{real} K[{len(u_eq)}][{nx}], got[{len(want)}];", "int i;",
                                f"if ({P}_schedule_at({_lit(value, scalar)}, K, &got[{nk}], &got[{nk + nx}]) != 0) "
                                f"return {e.check};",
                                f"for (i = 0; i < {nk}; ++i) got[i] = K[i / {nx}][i % {nx}];",
                                e.close("got", "want", len(want), scale)])

    t = design.library
    if t is not None:  # every entry's law at a knot and between knots (one in its mirror), and a selection
        rows = []
        for j, en in enumerate(t.entries):
            for k, mirrored in ((t.knot_ticks * (1 + j % (t.knots - 2)), False), (7 + t.knot_ticks * (j % (t.knots - 2)), True)):
                code = -(j + 1) if mirrored and t.mirror is not None else j + 1
                xk = t.nominal(j, k)[0]
                x = rnd(xk + rng.normal(0, 1, nx) * np.r_[0.002, 0.01, 0.01, 0.02, 0.1, 0.1])
                x = rnd(t.mirror_state(x)) if code < 0 else x
                xm = t.mirror_state(x) if code < 0 else x
                _, K, tau = t.nominal(j, k)
                scale = float(np.max(np.abs(tau) + np.abs(K) @ (np.abs(xm) + np.abs(xk))))
                rows.append((code, k, x, t.torques(code, k, x), scale))
        e.start()
        e.block(f"library_torques: each of the {len(t.entries)} entries at a knot and between knots",
                [f"static const int32_t code[{len(rows)}] = {{ {', '.join(str(r[0]) for r in rows)} }};",
                 f"static const int32_t tick[{len(rows)}] = {{ {', '.join(str(r[1]) for r in rows)} }};",
                 e.arr("x", [r[2] for r in rows]), e.arr("want", [r[3] for r in rows]),
                 e.arr("scale", [r[4] for r in rows]), f"{real} got[2];", "int k;",
                 f"for (k = 0; k < {len(rows)}; ++k) {{",
                 f"    {P}_library_torques(code[k], tick[k], &x[{nx} * k], got);",
                 f"    if (!{P}_self_test_close(got, &want[2 * k], 2, scale[k])) return {e.check};", "}"])
        j = len(t.entries) // 2
        x0 = rnd(t.entries[j].x[0])
        want = t.select(x0)
        e.start()
        e.block("library_select at an entry's start", [e.arr("x", x0), f"if ({P}_library_select(x) != {want}) return {e.check};"])
        w = design.library_seed
        if w is not None:  # the seed's test at its table's ends, on and above a threshold, and before it starts
            cases = [(SEED_TEST_FROM, w.quiet_ss[0]), (SEED_TEST_FROM, 2 * w.quiet_ss[0]), (w.ticks, w.quiet_ss[-1]),
                     (w.ticks, 2 * w.quiet_ss[-1]), (SEED_TEST_FROM - 1, 0.0)]
            e.start()
            e.block("library_seed_wait: the seed's test", [
                f"static const int32_t n[{len(cases)}] = {{ {', '.join(str(c[0]) for c in cases)} }};",
                e.arr("ss", [c[1] for c in cases]),
                f"static const int32_t want[{len(cases)}] = {{ {', '.join(str(w.wait(*c)) for c in cases)} }};",
                f"{P}_estimator est;", "int k;", f"{P}_estimator_reset(&est);",
                f"for (k = 0; k < {len(cases)}; ++k) {{",
                "    est.seed_n = n[k];", "    est.seed_ss = ss[k];",
                f"    if ({P}_library_seed_wait(&est) != want[k]) return {e.check};", "}"])
            if w.rest_ticks > 0:  # the rest seed: REST_TICKS readings seed with no wait, one fewer do not
                th = np.ravel(d.leg.inverse_numeric(x_eq[0], x_eq[1], x_eq[2]))
                args = ", ".join(f"m[{i}]" for i in range(4))
                e.start()
                # the count set just short (boot would otherwise run thousands of ticks), then one reading
                e.block("estimator_rest: the rest seed after LIBRARY_REST_TICKS readings, not before", [
                    e.arr("m", [th[0], th[1], x_eq[2], 0.0]), f"{P}_estimator est;", f"{real} tau[2];", "int r, st;",
                    "for (r = 0; r < 2; ++r) {",
                    f"    {P}_estimator_reset(&est);",
                    f"    if ({P}_estimator_rest(&est, {args}, tau) != {PU}_STATUS_SAFE_OUTPUT) return {e.check};",
                    f"    est.rest_n = {PU}_LIBRARY_REST_TICKS - 1 - r;",
                    f"    if ({P}_estimator_rest(&est, {args}, tau) != {PU}_STATUS_SAFE_OUTPUT) return {e.check};",
                    f"    st = {P}_controller_step(&est, {args}, tau);",
                    f"    if (!(st & {PU}_STATUS_ESTIMATOR_RESET) || est.rest_seeded != (r == 0)",
                    f"        || {P}_library_seed_wait(&est) != (r == 0 ? 0 : {PU}_LIBRARY_SEED_TICKS)) return {e.check};",
                    "}"])

    # Controller step: seed, a small move, non-finite samples held then the safe output, re-seed;
    # then a saturated tick on a fresh estimator.
    nm = n + d.gyro  # measured inputs, the gyro's rate last

    def measurement(x):
        if is_leg:
            th = np.ravel(d.leg.inverse_numeric(x[0], x[1], x[2]))
            return rnd([th[0], th[1], *x[2:n], *([x[n + 2]] if d.gyro else [])])
        return rnd(x[:n])

    def sequence(label, xs_or_nan):
        ref = ControllerStep(d)
        rows = []
        for item in xs_or_nan:
            m = np.full(nm, np.nan) if item is None else measurement(item)
            if item is None and is_leg:
                m = np.array([np.nan, *rows[0][0][1:]])  # theta1 lost, the rest as before
            out, st = ref.step(m)
            rows.append((m, out, st, output_scale(d, ref.last_x)))
        steps = len(rows)
        e.start()
        body = [e.arr("m", [r[0] for r in rows]), e.arr("want", [r[1] for r in rows]),
                e.arr("scale", [r[3] for r in rows]),
                f"static const int status[{steps}] = {{ {', '.join(e.status(r[2]) for r in rows)} }};",
                f"{P}_estimator est;", f"{real} got[{len(d.safe_output)}];", "int k;",
                f"{P}_estimator_reset(&est);", f"for (k = 0; k < {steps}; ++k) {{"]
        args = ", ".join(f"m[{nm} * k + {i}]" for i in range(nm))
        call = f"{P}_controller_step(&est, {args}, got)" if is_leg else f"{P}_controller_step(&est, &m[{n} * k], got)"
        no = len(d.safe_output)
        body += [f"    if ({call} != status[k]) return {e.check};",
                 f"    if (!{P}_self_test_close(got, &want[{no} * k], {no}, scale[k])) return {e.check};", "}"]
        e.block(label, body)

    base = x_eq.copy()
    base[:n] += 1e-3 * np.sign(np.arange(n) % 2 - 0.5)
    moved = base.copy()
    moved[:n] += 2e-5
    for _ in range(60):  # move towards the equilibrium until the command is unclamped
        if not ControllerStep(d).step(measurement(base))[1] & S.SATURATED:
            break
        base[:n] = x_eq[:n] + (base[:n] - x_eq[:n]) / 2
        moved = base + np.r_[np.full(n, 2e-5), np.zeros(n)]
    if d.gyro:  # the gyro reads a rate
        moved[n + 2] = 0.01
    sequence(f"controller_step: seed, move, {d.hold_ticks} held + 1 safe tick, re-seed",
             [base, moved] + [None] * (d.hold_ticks + 1) + [base])
    sat = x_eq.copy()
    sat[1 if n > 1 else 0] += 0.2
    sequence("controller_step: saturated", [sat])
    if t is not None:
        start = t.entries[len(t.entries) // 2].x[0]
        sequence("controller_step: from a library entry's start, tracked", [start] * 3)

    bound = _lit(SELF_TEST_BOUND[scalar], scalar)
    fabs = "fabsf" if scalar == "float" else "fabs"
    return "\n".join([
        "/* Self-test bound: agreement relative to the size of the summed terms of each check; at",
        " * most 10x the largest forward-dynamics error modelgen's tests measure over 10^4 states. */",
        f"#define {PU}_SELF_TEST_BOUND {bound}",
        "",
        f"static inline int {P}_self_test_close(const {real} *got, const {real} *want, int n, {real} scale)",
        "{", "    int i;", "    for (i = 0; i < n; ++i) {",
        f"        if (!({fabs}(got[i] - want[i]) <= {PU}_SELF_TEST_BOUND * scale)) return 0;", "    }",
        "    return 1;", "}", "",
        "/* Known-answer self-test: vectors computed by modelgen's Python references (double) at",
        " * build time, unsaturated and saturated, the fault path included. Returns 0 if the compiled",
        f" * code agrees within {PU}_SELF_TEST_BOUND, else the number of the first failing check",
        f" * (1..{e.check}). Call it at boot and do not drive the actuators unless it returns 0. */",
        f"static inline int {P}_self_test(void)", "{", *e.lines, "    return 0;", "}"])
