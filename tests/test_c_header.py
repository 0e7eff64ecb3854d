"""Generated C headers: strict compilation with gcc and clang, float and double, and test
vectors against the Python references (CasADi forward dynamics, sympy energy and GRF,
numpy LQR law, the 5-bar kinematics) at 1000 random states each."""
import re
import shutil
import subprocess

import numpy as np
import pytest
import sympy as sp
from c_harness import STRICT, CLib, compile_library

from modelgen import ROOT
from modelgen.build import build_outputs
from modelgen.codegen.selftest import SELF_TEST_BOUND
from modelgen.config import load, read_text
from modelgen.symbolic import models
from modelgen.symbolic.kinematics import FiveBarLeg
from modelgen.symbolic.model import time_derivative
from modelgen.symbolic.numerics import casadi_model

CASES = {
    "minitaur": (None, ROOT / "examples" / "minitaur.toml"),
    "acrobot": (None, ROOT / "examples" / "acrobot.toml"),
    "cartpole": (ROOT / "examples" / "cartpole.py", ROOT / "examples" / "cartpole.toml"),
}
# The same model with the other [estimator] kinds (their controller step reads the gyro) and with
# a gain schedule over delta. Their
# dynamics functions are minitaur's (measured under CASES); the step, the compile flags and the
# self-test are checked for them too (STEP_CASES).
GYRO_TABLE = '\n[estimator]\nkind = "gyro"\npitch_filter_tau = 1.0\n'
SCHEDULE_TABLE = '\n[schedule]\nparameter = "delta"\nvalues = [0.14, 0.17, 0.2, 0.23, 0.26]\n'
ESTIMATOR_CASES = {
    "minitaur_gyro": (None, ROOT / "examples" / "minitaur.toml", GYRO_TABLE),
    "minitaur_robust": (None, ROOT / "examples" / "minitaur_robust.toml"),
    "minitaur_schedule": (None, ROOT / "examples" / "minitaur.toml", SCHEDULE_TABLE),  # gains over delta
    "minitaur_contact": (None, ROOT / "examples" / "minitaur_contact.toml"),   # the toe's contact kept
    "minitaur_recovery": (None, ROOT / "examples" / "minitaur_recovery.toml"),  # and a trajectory library
}
STEP_CASES = {**CASES, **ESTIMATOR_CASES}
N_SAMPLES = 1000
# Agreement bounds, relative to the size of the summed terms (see _close). Each float bound is
# at most 10x the largest error measured over 10^4 states and the three models
# (test_error_bounds_are_measured prints and checks both sides); the double ones likewise.
TOL = {"double": SELF_TEST_BOUND["double"], "float": SELF_TEST_BOUND["float"]}


def load_case(name, scalar):
    model_file, cfg, *extra = STEP_CASES[name]
    text = read_text(cfg) + "".join(extra)
    model = models.load_file(model_file) if model_file else models.get(name.split("_")[0])
    config = load(model, text, str(cfg)).with_scalar(scalar)
    return model, config


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out = {}
    for name in STEP_CASES:
        for scalar in ("float", "double"):
            model, config = load_case(name, scalar)
            files, report = build_outputs(model, config)
            d = tmp_path_factory.mktemp(f"{name}_{scalar}")
            for fname, text in files.items():
                (d / fname).write_text(text)
            out[name, scalar] = (model, config, d / f"{config.prefix}.h", report)
    return out


def functions_of(model, config=None):
    f = ["forward_dynamics", "lqr_control", "energy", "self_test", "estimator", "estimator_reset"]
    gyro = config is not None and config.estimator.kind != "differences"
    f.append(("controller_step_gyro" if gyro else "controller_step_leg") if model.extras.get("leg") else "controller_step")
    if model.com is not None:
        f.append("ground_reaction_force")
    if model.extras.get("leg"):
        f += ["leg_from_motors", "motors_from_leg", "motor_torques", "virtual_inputs"]
    if config is not None and config.encoder is not None:
        f.append("encoder_angle")
    return f


# The flag combinations the header states it supports (its comment lists them).
FLAG_SETS = [["-std=c99"], ["-std=gnu99"], ["-std=c99", "-ffp-contract=fast", "-march=native"],
             ["-std=gnu99", "-ffp-contract=off"], ["-std=c99", "-fno-math-errno"]]


@pytest.mark.parametrize("compiler", ["gcc", "clang"])
@pytest.mark.parametrize("scalar", ["float", "double"])
@pytest.mark.parametrize("name", list(STEP_CASES))
@pytest.mark.slow
def test_compiles_warning_free_and_self_test_passes(built, name, scalar, compiler, tmp_path):
    """Strict warnings under every stated flag set, and the self-test passes in each build
    (with FMA contraction on, too: -march=native has FMA here)."""
    if shutil.which(compiler) is None:
        pytest.fail(f"{compiler} not installed (tools/apt-packages.txt lists it)")
    model, config, header, _ = built[name, scalar]
    src = tmp_path / "use.c"
    src.write_text(f'#include "{header.name}"\n#include <stdio.h>\n'
                   f'int main(void) {{ int r = {config.prefix}_self_test(); printf("%d\\n", r); return r; }}\n')
    strict = [f for f in STRICT if not f.startswith("-std=")]
    for flags in FLAG_SETS:
        exe = tmp_path / "a"
        r = subprocess.run([compiler, *strict, *flags, "-O2", "-I", str(header.parent), str(src), "-o", str(exe),
                            "-lm"], capture_output=True, text=True)
        assert r.returncode == 0 and r.stderr == "", (flags, r.stderr)
        r = subprocess.run([str(exe)], capture_output=True, text=True)
        assert r.returncode == 0 and r.stdout.strip() == "0", (flags, r.stdout)
    compile_library(header, config.prefix, functions_of(model, config), tmp_path, compiler)


@pytest.mark.parametrize("scalar", ["float", "double"])
@pytest.mark.parametrize("name", list(STEP_CASES))
def test_compiles_as_cplusplus(built, name, scalar, tmp_path):
    """g++ and clang++, C++11 and C++17, -Wall -Wextra -Werror. (The functions are static
    inline, so C++ gives them internal linkage; the extern "C" block keeps the typedefs and any
    future non-static function C-linked.)"""
    model, config, header, _ = built[name, scalar]
    P = config.prefix
    src = tmp_path / "use.cpp"
    src.write_text(f'#include "{header.name}"\n'
                   f'static_assert(sizeof({P}_real) > 0, "");\n'
                   f'int main() {{ {P}_estimator est; {P}_estimator_reset(&est); return {P}_self_test(); }}\n')
    for cxx in ("g++", "clang++"):
        for std in ("-std=c++11", "-std=c++17"):
            exe = tmp_path / "a"
            r = subprocess.run([cxx, std, "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O2", "-I", str(header.parent),
                                str(src), "-o", str(exe)], capture_output=True, text=True)
            assert r.returncode == 0 and r.stderr == "", (cxx, std, r.stderr)
            assert subprocess.run([str(exe)]).returncode == 0, (cxx, std)
    text = header.read_text()
    assert '#ifdef __cplusplus\nextern "C" {' in text


def test_fast_math_is_refused(built, tmp_path):
    """The NaN/inf checks of the fault contract need IEEE semantics: -ffast-math is an error."""
    _, config, header, _ = built["minitaur", "float"]
    src = tmp_path / "use.c"
    src.write_text(f'#include "{header.name}"\nint main(void) {{ return 0; }}\n')
    for flag in ("-ffast-math", "-ffinite-math-only"):
        r = subprocess.run(["gcc", "-std=c99", flag, "-I", str(header.parent), str(src), "-o", str(tmp_path / "a"),
                            "-lm"], capture_output=True, text=True)
        assert r.returncode != 0 and "do not compile with -ffast-math" in r.stderr, (flag, r.stderr)


@pytest.mark.parametrize("scalar", ["float", "double"])
@pytest.mark.parametrize("name", list(STEP_CASES))
def test_header_is_self_contained_c99(built, name, scalar):
    text = built[name, scalar][2].read_text()
    assert set(re.findall(r"#include\s*<([^>]+)>", text)) <= {"math.h", "stdint.h"}
    assert "malloc" not in text and "#include \"" not in text
    # every file-scope object is const: no mutable globals
    for line in text.splitlines():
        if line.startswith("static ") and "(" not in line:
            assert line.startswith("static const "), line
    if scalar == "float":
        code = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
        literals = re.findall(r"(?<![\w.])(\d+\.\d*(?:e[-+]?\d+)?|\d+e[-+]?\d+)(f?)", code)
        assert literals and all(suffix == "f" for _, suffix in literals), [l for l in literals if not l[1]]
        assert not re.search(r"\b(sin|cos|tan|sqrt|acos|asin|atan|atan2|pow|fabs|exp|log)\(", code)
        assert "double" not in code


def _samples(model, config, report, rng, n_samples=N_SAMPLES):
    n = len(model.coordinates)
    x_eq = np.array(report["equilibrium"]["x_eq"])
    X = np.tile(x_eq, (n_samples, 1))
    X[:, :n] += rng.uniform(-0.5, 0.5, (n_samples, n))
    X[:, n:] = rng.normal(0, 1.0, (n_samples, n))
    if model.extras.get("leg"):
        L1, L2 = (config.parameters[k] for k in model.extras["leg"])
        X[:, 0] = rng.uniform(L2 - L1 + 0.02, L1 + L2 - 0.02, n_samples)
    U = rng.uniform(config.u_min, config.u_max, (n_samples, len(model.inputs)))
    return X, U


def unclamped_states(report, config, rng, n_samples, factor=(0.0, 1.2)):
    """States x_eq + r d (d a random direction) with r uniform in factor x the radius at which
    the first input reaches its limit: with factor (0, 1.2) about 83 % are unclamped."""
    K = np.array(report["K_discrete"])
    x_eq, u_eq = (np.array(report["equilibrium"][k]) for k in ("x_eq", "u_eq"))
    room = np.minimum(config.u_max - u_eq, u_eq - config.u_min)
    D = rng.normal(0, 1, (n_samples, len(x_eq)))
    r_lim = np.min(room / (np.abs(D @ K.T) + 1e-300), axis=1)
    return x_eq + D * (rng.uniform(*factor, n_samples) * r_lim)[:, None]


def _err(c, ref, scale=None):
    """Error relative to the size of the output vector, or to ``scale``: the magnitude of the
    terms that are summed, where they cancel (a dot product's condition)."""
    c, ref = np.atleast_1d(c).astype(float), np.atleast_1d(ref).astype(float)
    scale = max(np.max(np.abs(ref)) if scale is None else scale, 1e-300)
    return float(np.max(np.abs(c - ref)) / scale)


def _close(c, ref, scalar, what, scale=None):
    err = _err(c, ref, scale)
    assert err <= TOL[scalar], f"{what}: relative error {err:.3g} > {TOL[scalar]:g}"
    return err


N_MEASURE = 10_000
# Per-function bounds (relative, as _err), each <= 10x the max measured over N_MEASURE states
# and the three models; test_error_bounds_are_measured checks both sides.
BOUNDS = {
    # measured: 2.8e-6, 2.9e-7, 1.1e-5 (minitaur), 1.6e-7 (cartpole)
    "float": {"forward_dynamics": 1e-5, "energy": 1e-6, "ground_reaction_force": 5e-5, "lqr_control": 5e-7},
    # measured: 6.7e-15, 6.7e-16, 2.0e-14; lqr_control: see A_PRIORI
    "double": {"forward_dynamics": 5e-14, "energy": 5e-15, "ground_reaction_force": 1e-13,
               "lqr_control": 2 * 7 * 2.0**-53 / (1 - 7 * 2.0**-53)},
}
# Bounds from rounding analysis, not from a measurement: the double LQR law is one dot product
# of at most 7 terms (minitaur), and the reference's numpy/BLAS dot rounds differently per host
# and version (measured 3.4e-16 in an earlier environment, 6.1e-18 with numpy 2.4.6 and
# scipy-openblas 0.3.31, on the same law and the same C). The
# bound is both sums' a-priori error, 2 gamma_7 = 2 * 7u / (1 - 7u), u = 2^-53, relative to the
# sum of |terms|; the measured error must stay below it.
A_PRIORI = {("double", "lqr_control")}


def measure_errors(model, config, report, header, tmp_path, n_samples=N_MEASURE, seed=7):
    """Largest error of each function against the Python references over n_samples states."""
    scalar = config.scalar
    lib = CLib(compile_library(header, config.prefix, functions_of(model, config), tmp_path), scalar)
    rng = np.random.default_rng(seed)
    X, U = _samples(model, config, report, rng, n_samples)
    Xu = unclamped_states(report, config, rng, n_samples)
    cm = casadi_model(model)
    p = [config.parameters[k] for k in cm.parameter_names]
    values = {model.symbol(k): v for k, v in config.parameters.items()}
    T = sp.lambdify(model.states, sp.sympify(model.kinetic).subs(values), "numpy")
    V = sp.lambdify(model.states, sp.sympify(model.potential).subs(values), "numpy")
    K = np.array(report["K_discrete"])
    x_eq, u_eq = (np.array(report["equilibrium"][k]) for k in ("x_eq", "u_eq"))
    grf = None
    if model.com is not None:
        acc = [time_derivative(c, model.coordinates, 2) for c in model.com]
        grf = sp.lambdify(list(model.states) + list(model.accelerations),
                          [(model.total_mass * acc[0]).subs(values),
                           (model.total_mass * (acc[1] + model.gravity)).subs(values)], "numpy")
    if scalar == "float":  # compare against the reference at the float-rounded inputs
        X, U, Xu = (a.astype(np.float32).astype(float) for a in (X, U, Xu))
    errs = {k: 0.0 for k in BOUNDS[scalar] if k != "ground_reaction_force" or grf is not None}
    unclamped = 0
    for x, u, xu in zip(X, U, Xu):
        xdot = np.array(cm.forward_dynamics(x, u, p)).ravel()
        errs["forward_dynamics"] = max(errs["forward_dynamics"], _err(lib.forward_dynamics(x, u), xdot))
        t_, v_ = float(T(*x)), float(V(*x))
        errs["energy"] = max(errs["energy"], _err(lib.energy(x), t_ + v_, abs(t_) + abs(v_)))
        acc_u = u_eq - K @ (xu - x_eq)
        u_ref = np.clip(acc_u, config.u_min, config.u_max)
        unclamped += bool(np.all(u_ref == acc_u))
        terms = np.abs(u_eq) + np.abs(K) @ (np.abs(xu) + np.abs(x_eq))
        errs["lqr_control"] = max(errs["lqr_control"], _err(lib.lqr_control(xu, len(u)), u_ref, np.max(terms)))
        if grf is not None:
            errs["ground_reaction_force"] = max(errs["ground_reaction_force"],
                                                _err(lib.ground_reaction_force(x, u), grf(*x, *xdot[len(x) // 2:])))
    return errs, unclamped / n_samples


@pytest.fixture(scope="module")
def measured(built, tmp_path_factory):
    out = {}
    for key, (model, config, header, report) in built.items():
        if key[0] not in CASES:
            continue
        out[key] = measure_errors(model, config, report, header, tmp_path_factory.mktemp("m"))
    return out


@pytest.mark.parametrize("scalar", ["float", "double"])
@pytest.mark.parametrize("name", list(CASES))
@pytest.mark.slow
def test_c_agrees_with_python_reference(measured, name, scalar):
    errs, unclamped = measured[name, scalar]
    assert unclamped >= 0.8, f"only {unclamped:.0%} of the LQR samples are unclamped"
    for func, err in errs.items():
        assert err <= BOUNDS[scalar][func], f"{name} {scalar} {func}: error {err:.3g} > {BOUNDS[scalar][func]:g}"


@pytest.mark.parametrize("scalar", ["float", "double"])
def test_error_bounds_are_measured(measured, scalar):
    """Each bound holds and is at most 10x the largest measured error: a bound that hides a
    real error, or one left loose after the code got better, fails here."""
    for func, bound in BOUNDS[scalar].items():
        worst = max(errs[func] for (name, sc), (errs, _) in measured.items() if sc == scalar and func in errs)
        print(f"{scalar} {func}: max error {worst:.3g} over {N_MEASURE} states x models, bound {bound:g}")
        if (scalar, func) in A_PRIORI:
            assert worst <= bound, (func, worst, bound)
        else:
            assert worst <= bound <= 10 * worst, (func, worst, bound)
    assert SELF_TEST_BOUND[scalar] == BOUNDS[scalar]["forward_dynamics"]


def test_constants_rounded_to_4_digits_fail(tmp_path, monkeypatch):
    """Power: a header whose constants are printed to 4 significant digits fails the float bound."""
    from modelgen.codegen import c_printer, functions, header

    model, config = load_case("minitaur", "float")
    original = c_printer.c_literal

    def rounded(value, scalar):
        v = float(value)
        return original(float(f"{v:.3e}") if np.isfinite(v) and v != 0 else v, scalar)

    for module in (c_printer, functions, header):  # the header's constants (each binds c_literal)
        monkeypatch.setattr(module, "c_literal", rounded)
    files, report = build_outputs(model, config)
    header = tmp_path / "minitaur.h"
    header.write_text(files["minitaur.h"])
    errs, _ = measure_errors(model, config, report, header, tmp_path, n_samples=1000)
    assert errs["forward_dynamics"] > BOUNDS["float"]["forward_dynamics"], errs


@pytest.mark.parametrize("scalar", ["float", "double"])
def test_leg_functions_agree_with_kinematics(built, scalar, tmp_path):
    model, config, header, _ = built["minitaur", scalar]
    lib = CLib(compile_library(header, config.prefix, functions_of(model), tmp_path), scalar)
    leg = FiveBarLeg(config.parameters["L1"], config.parameters["L2"])
    rng = np.random.default_rng(3)
    for _ in range(N_SAMPLES):
        l, gamma, phi = rng.uniform(0.11, 0.29), rng.uniform(-0.6, 0.6), rng.uniform(1.0, 2.1)
        F, tau = rng.uniform(0, 120), rng.uniform(-14, 14)
        if scalar == "float":
            l, gamma, phi, F, tau = (float(np.float32(v)) for v in (l, gamma, phi, F, tau))
        status, th = lib.motors_from_leg(l, gamma, phi)
        assert status == 0
        _close(th, np.ravel(leg.inverse_numeric(l, gamma, phi)), scalar, "motors_from_leg")
        t1, t2 = (float(v) for v in np.ravel(leg.inverse_numeric(l, gamma, phi)))
        if scalar == "float":
            t1, t2 = float(np.float32(t1)), float(np.float32(t2))
        status, lg = lib.leg_from_motors(t1, t2, phi)
        assert status == 0
        _close(lg, np.ravel(leg.forward_numeric(t1, t2, phi)), scalar, "leg_from_motors")
        status, mt = lib.motor_torques(l, F, tau)
        assert status == 0
        _close(mt, np.ravel(leg.motor_torques_numeric(F, tau, l, legs=config.legs)), scalar, "motor_torques")
        # the round trip through both legs gives back the commanded (F, tau)
        status, v = lib.virtual_inputs(l, float(mt[0]), float(mt[1]))
        assert status == 0
        _close(v, [F, tau], scalar, "virtual_inputs")
    # outside the reach: status -1 and outputs untouched
    for bad_l in (0.05, 0.1, 0.3000001, 0.35, float("nan")):
        assert lib.motors_from_leg(bad_l, 0.0, 1.5)[0] == -1
        status, out = lib.motor_torques(bad_l, 50.0, 0.0)
        assert status == -1 and np.all(np.isnan(out))
    assert lib.leg_from_motors(1.0, 0.5, 1.5)[0] == -1


def test_lqr_control_saturates(built, tmp_path):
    model, config, header, report = built["minitaur", "double"]
    lib = CLib(compile_library(header, config.prefix, functions_of(model), tmp_path), "double")
    x = np.array(report["equilibrium"]["x_eq"]) + [0.05, 0.3, -0.3, 0, 0, 0]
    u = lib.lqr_control(x, 2)
    assert np.all(u >= config.u_min) and np.all(u <= config.u_max)
    assert np.any(u == config.u_min) or np.any(u == config.u_max)
    np.testing.assert_array_equal(lib.lqr_control(report["equilibrium"]["x_eq"], 2), report["equilibrium"]["u_eq"])


@pytest.mark.parametrize("scalar", ["float", "double"])
def test_sanitizers(built, scalar, tmp_path):
    """The generated functions run clean under AddressSanitizer and UBSan."""
    model, config, header, _ = built["minitaur", scalar]
    r_ = config.prefix + "_real"
    P = config.prefix
    src = tmp_path / "san.c"
    src.write_text(f"""#include "{header.name}"
#include <stdio.h>
int main(void) {{
    {r_} x[6], u[2], xdot[6], grf[2], th[2], mt[2], l, g;
    int i, k, bad = 0;
    for (k = 0; k < 2000; ++k) {{
        for (i = 0; i < 6; ++i) x[i] = {P}_x_eq[i] + ({r_})(0.05 * ((k * 7 + i * 13) % 17 - 8) / 8.0);
        {P}_lqr_control(x, u);
        {P}_forward_dynamics(x, u, xdot);
        {P}_ground_reaction_force(x, u, grf);
        if ({P}_motors_from_leg(x[0], x[1], x[2], th) == 0 && {P}_leg_from_motors(th[0], th[1], x[2], &l, &g) == 0)
            bad += (fabs((double)(l - x[0])) > 1e-3);
        if ({P}_motor_torques(x[0], u[0], u[1], mt) != 0) bad++;
        bad += !({P}_energy(x) == {P}_energy(x));
        bad += !(xdot[5] == xdot[5]);
    }}
    printf("%d\\n", bad);
    return bad != 0;
}}
""")
    exe = tmp_path / "san"
    cmd = ["gcc", "-std=c99", "-g", "-O1", "-fsanitize=address,undefined", "-fno-sanitize-recover=all",
           "-I", str(header.parent), str(src), "-o", str(exe), "-lm"]
    subprocess.run(cmd, check=True, capture_output=True)
    r = subprocess.run([str(exe)], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "0", r.stdout + r.stderr


@pytest.mark.parametrize("scalar", ["float", "double"])
def test_sincos_accuracy(built, scalar, tmp_path):
    """The header's sincos against the C library over small, medium and huge angles."""
    model, config, header, _ = built["minitaur", scalar]
    r_ = config.prefix + "_real"
    src = tmp_path / "sc.c"
    src.write_text(f'#include "{header.name}"\n'
                   f"void w_sincos(const {r_} *x, {r_} *s, {r_} *c, int n);\n"
                   f"void w_sincos(const {r_} *x, {r_} *s, {r_} *c, int n) "
                   f"{{ int i; for (i = 0; i < n; ++i) {config.prefix}_sincos(x[i], &s[i], &c[i]); }}\n")
    lib_path = tmp_path / "libsc.so"
    subprocess.run(["gcc", *STRICT, "-O2", "-fPIC", "-shared", "-I", str(header.parent), str(src), "-o",
                    str(lib_path), "-lm"], check=True)
    import ctypes
    lib = ctypes.CDLL(str(lib_path))
    dt = np.float32 if scalar == "float" else np.float64
    rng = np.random.default_rng(11)
    x = np.concatenate([rng.uniform(-4, 4, 20000), rng.uniform(-1e3, 1e3, 5000), rng.uniform(-1e7, 1e7, 500),
                        np.arange(-40, 41) * np.pi / 4, [0.0, -0.0, 1e-30]]).astype(dt)
    s, c = np.zeros_like(x), np.zeros_like(x)
    ptr = lambda a: a.ctypes.data_as(ctypes.c_void_p)
    lib.w_sincos(ptr(x), ptr(s), ptr(c), ctypes.c_int(len(x)))
    xd = x.astype(np.float64)
    # error bound: a few units in the last place of the scalar type, relative to 1
    ulp = np.finfo(dt).eps
    bound = 4 * ulp * np.maximum(1.0, np.abs(xd) * ulp * 2 ** 4) if scalar == "float" else 4 * ulp
    assert np.all(np.abs(s - np.sin(xd)) <= bound)
    assert np.all(np.abs(c - np.cos(xd)) <= bound)


@pytest.mark.parametrize("name,scalar", [("minitaur", "float"), ("cartpole", "double")])
def test_self_test_covers_and_catches_each_check(built, name, scalar, tmp_path):
    """The self-test holds forward dynamics, energy, unsaturated and saturated LQR, the leg maps
    and controller-step sequences; corrupting the known answer of check k makes it return k."""
    model, config, header, _ = built[name, scalar]
    text = header.read_text()
    checks = re.findall(r"/\* check (\d+): ([^*]+)\*/", text)
    labels = " | ".join(label for _, label in checks)
    for part in ("forward_dynamics", "energy", "lqr_control, unsaturated", "lqr_control, saturated",
                 "controller_step: seed, move", "controller_step: saturated"):
        assert part in labels, part
    if model.extras.get("leg"):
        assert "leg_from_motors" in labels and "motor_torques" in labels
    P = config.prefix
    for number, label in checks:
        start = text.index(f"/* check {number}: ")
        m = re.compile(r"want\[\d+\] = \{ ([^}]*)\}").search(text, start)
        values = m.group(1).strip().split(", ")
        i = next(i for i, v in enumerate(values) if float(v.rstrip("f")) != 0)  # a non-zero answer
        v = values[i]
        values[i] = v[1:] if v.startswith("-") else "-" + v
        bad = tmp_path / number
        bad.mkdir()
        (bad / header.name).write_text(text[:m.start(1)] + ", ".join(values) + " " + text[m.end(1):])
        src = bad / "t.c"
        src.write_text(f'#include "{header.name}"\nint main(void) {{ return {P}_self_test(); }}\n')
        subprocess.run(["gcc", "-std=c99", "-O1", "-I", str(bad), str(src), "-o", str(bad / "t"), "-lm"], check=True)
        assert subprocess.run([str(bad / "t")]).returncode == int(number), label


def test_latency_ordered_chains_put_the_late_operand_last():
    """With a latency table the printer chains a sum or product in order of availability
    (C may not reassociate, so this is the executed order): the operand that arrives last
    (a sincos output, a quotient) enters in the last operation; values are unchanged."""
    from modelgen.codegen.c_printer import CPrinter
    a, b, c, s = sp.symbols("a b c s")
    p = CPrinter("double", {})
    p.ready = {a: 0, b: 0, c: 0, s: 40}
    assert p.doprint(s * a + b + 2 * c).endswith("a*s")
    assert p.doprint(a * b * s * 3).endswith("*s") and p.doprint(a * b * s * 3).startswith("3.0*")
    assert p.doprint(b - s * c).endswith(" - c*s")
    p.ready = {a: 40, b: 0, c: 0, s: 0}
    assert p.doprint(s * a + b + 2 * c).endswith("s*a")
    e = a - 3 * b * c + s * a / 7 - 1
    vals = {a: 0.3, b: -1.7, c: 2.9, s: 0.11}
    text = p.doprint(e)
    got = eval(text.replace("1.0/", "1/"), {}, {k.name: v for k, v in vals.items()})
    assert abs(got - float(e.subs(vals))) <= 4e-16 * 10


def test_minitaur_forward_dynamics_critical_path_shortened():
    """The latency model's critical path of the Minitaur forward dynamics printed in chain order
    is shorter than printed in sympy's order (measured: ~0.95x -> ~0.8x CasADi's time for
    dependent calls, benchmarks/dynamics_codegen.py)."""
    from modelgen.codegen.c_printer import LATENCY, CPrinter
    from modelgen.codegen.functions import forward_dynamics_kernel, sincos_pairs
    from modelgen.config import builtin
    model, cfg = models.get("minitaur"), builtin("minitaur")
    fd = forward_dynamics_kernel(model, {model.symbol(k): v for k, v in cfg.parameters.items()})
    pairs = sincos_pairs(fd)

    def path(ordered: bool) -> int:
        p = CPrinter("double", {})
        p.ready, t = {}, {}
        for sym, expr in fd.temporaries:
            if sym in pairs:
                t[sym] = max(0, chain_time(p, pairs[sym][0], t, ordered)) + LATENCY["call"]
            else:
                t[sym] = chain_time(p, expr, t, ordered)
            p.ready[sym] = t[sym]
        return max(chain_time(p, e, t, ordered) for _, e in fd.outputs)

    def chain_time(p, expr, t, ordered):
        if expr.is_Number:
            return -1
        if expr.is_Symbol:
            return t.get(expr, 0)
        if expr.is_Add or expr.is_Mul:  # the printer's order, or sympy's; C chains left to right
            if ordered:
                args = p._ordered(expr.args)
            else:
                args = list(expr.as_ordered_terms()) if expr.is_Add else list(expr.as_ordered_factors())
            r = chain_time(p, args[0], t, ordered)
            for a in args[1:]:
                r = max(r, chain_time(p, a, t, ordered)) + LATENCY["add" if expr.is_Add else "mul"]
            return r
        return p.latency(expr)

    assert path(True) < path(False) - 8
