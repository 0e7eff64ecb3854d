"""Models of 10+ DOF: the cart_pendulum_N family builds, its generated C (numeric LDL^T of
M(q)) agrees with CasADi within a bound that grows with cond(M), designs and simulates."""
import ctypes

import numpy as np
import pytest
import sympy as sp

from modelgen.build import build_outputs
from modelgen.codegen import selftest
from modelgen.config import builtin
from modelgen.errors import VerificationError
from modelgen.sim import load_library
from modelgen.symbolic import models
from modelgen.symbolic.linearization import linearize, numeric_linearization
from modelgen.symbolic.mechanics import derive
from modelgen.symbolic.numerics import casadi_model


def c_forward_dynamics(model, cfg):
    P, r = cfg.prefix, f"{cfg.prefix}_real"
    files, rep = build_outputs(model, cfg)
    shim = (f'#include "{P}.h"\nint mg_fd(const {r} *x, const {r} *u, {r} *xdot);\n'
            f"int mg_fd(const {r} *x, const {r} *u, {r} *xdot) {{ return {P}_forward_dynamics(x, u, xdot); }}\n")
    lib = load_library({f"{P}.h": files[f"{P}.h"], "sim.c": shim})
    dp = ctypes.POINTER(ctypes.c_double)

    def f(x, u):
        x, u, out = (np.ascontiguousarray(v, dtype=np.float64) for v in (x, u, np.zeros(len(x))))
        assert lib.mg_fd(x.ctypes.data_as(dp), u.ctypes.data_as(dp), out.ctypes.data_as(dp)) == 0
        return out
    return f, rep


@pytest.mark.parametrize("n_links", [4, 10])
@pytest.mark.slow
def test_generated_dynamics_match_casadi(n_links):
    """200 random states: |C - CasADi| <= PER_CONDITION_BOUND * cond(M) * max|ref| (double)."""
    model = models.get(f"cart_pendulum_{n_links}")
    cfg = builtin(model.name).with_scalar("double")
    f, rep = c_forward_dynamics(model, cfg)
    cm = casadi_model(model)
    p = [cfg.parameters[k] for k in cm.parameter_names]
    n = len(model.coordinates)
    M_of = sp.lambdify([list(model.coordinates), list(model.parameter_symbols)], derive(model).M, "numpy")
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(200):
        x = np.r_[rng.uniform(-0.3, 0.3, n), rng.normal(0, 1, n)]
        u = rng.uniform(-50, 50, 1)
        ref = np.array(cm.forward_dynamics(x, u, p)).ravel()
        cond = np.linalg.cond(np.array(M_of(list(x[:n]), [cfg.parameters[q.name] for q in model.parameters]), float))
        worst = max(worst, np.abs(f(x, u) - ref).max() / (np.abs(ref).max() * cond))
    assert worst <= selftest.PER_CONDITION_BOUND["double"]


def test_numeric_ldl_agrees_with_the_symbolic_one(monkeypatch):
    """cart_pendulum_2 (3 coordinates) takes the symbolic LDL^T; forced numeric, the two
    headers' forward dynamics agree to 1e-12 relative (measured 4e-15)."""
    from modelgen.codegen import functions as cg
    model = models.get("cart_pendulum_2")
    cfg = builtin(model.name).with_scalar("double")
    f_sym, _ = c_forward_dynamics(model, cfg)
    monkeypatch.setattr(cg, "SYMBOLIC_LDL_MAX", 1)
    cg.model_ldl.cache_clear()
    try:
        f_num, _ = c_forward_dynamics(model, cfg)
    finally:
        cg.model_ldl.cache_clear()
    rng = np.random.default_rng(3)
    for _ in range(100):
        x, u = np.r_[rng.uniform(-1, 1, 3), rng.normal(0, 1, 3)], rng.uniform(-50, 50, 1)
        a, b = f_sym(x, u), f_num(x, u)
        assert np.abs(a - b).max() <= 1e-12 * np.abs(a).max()


@pytest.mark.parametrize("name", ["minitaur", "acrobot", "cart_pendulum_2"])
def test_numeric_linearization_equals_the_symbolic(name):
    model, cfg = models.get(name), builtin(name)
    A, B, x, u = linearize(model).numeric(cfg.parameters)
    An, Bn, xn, un = numeric_linearization(model, cfg.parameters)
    assert np.allclose(An, A, rtol=1e-12, atol=1e-12 * np.abs(A).max())
    assert np.allclose(Bn, B, rtol=1e-12, atol=1e-12 * np.abs(B).max()) and np.array_equal(x, xn)


def test_numeric_equilibrium_check():
    model, cfg = models.get("cart_pendulum_4"), builtin("cart_pendulum_4")
    import dataclasses
    tilted = dataclasses.replace(model, equilibrium=tuple((s, sp.Rational(1, 10) if s.name == "theta1" else v)
                                                          for s, v in model.equilibrium))
    with pytest.raises(VerificationError, match="theta1 equation residual"):
        numeric_linearization(tilted, cfg.parameters)


@pytest.mark.slow
def test_twelve_links_design_and_verify():
    """cart_pendulum_12 (13 coordinates): controllable, a stable discrete design, every
    generic check of `modelgen verify` passing."""
    import modelgen as mg
    model = models.get("cart_pendulum_12")
    _, rep = build_outputs(model, builtin(model.name))
    assert rep["controllable"] and len(rep["states"]) == 26
    assert max(np.hypot(*z) for z in rep["eig_closed_loop_discrete"]) < 1
    results = mg.checks(model)
    assert all(ok is not False for _, ok, _ in results), [r for r in results if r[1] is False]


def test_cart_pendulum_simulates(tmp_path):
    model, cfg = models.get("cart_pendulum_3"), builtin("cart_pendulum_3")
    import modelgen as mg
    assert mg.simulate(model, cfg).outcome == "converged"  # from theta1 = 1 deg (its config)


@pytest.mark.parametrize("name", ["cart_pendulum_0", "cart_pendulum_21", "cart_pendulum_05"])
def test_family_names_out_of_range_are_unknown(name, tmp_path):
    import subprocess
    import sys

    from modelgen import ROOT
    r = subprocess.run([sys.executable, "-m", "modelgen.cli", "build", "--model", name, "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2 and f"unknown model '{name}'" in r.stderr and "N = 1 ... 20" in r.stderr


@pytest.mark.slow
def test_an_unsolvable_riccati_is_one_line_not_an_internal_error(tmp_path):
    """The 12-link cart pendulum with R 1e3 times the built-in's (u_max 20 -> 0.632 N): scipy's
    Schur method fails balanced ("Failed to find a finite solution") and returns a
    non-stabilizing S unbalanced; the build refuses in one line naming what to change, exit 2
    (it was `internal error: LinAlgError`)."""
    from cli_runner import run_cli
    from modelgen.config import builtin
    cfg = tmp_path / "c.toml"
    cfg.write_text(builtin("cart_pendulum_12").text.replace("u_max = [20.0]", "u_max = [0.632455532]"))
    r = run_cli("build", str(cfg), "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and r.stdout == "", (r.returncode, r.stderr)
    assert len(r.stderr.strip().splitlines()) == 1 and "rescale Q and R" in r.stderr, r.stderr
    assert not (tmp_path / "o").exists()


def test_an_ill_scaled_riccati_is_solved_rescaled():
    """The 12-link cart pendulum with Q 1e4 times the built-in's: scipy's Schur method fails on
    it as given ("Failed to find a finite solution", an internal error before) and solves it
    rescaled (states by sqrt(Q_ii), inputs by sqrt(R_ii)); the answer stabilizes and satisfies
    the CARE to 1e-10 of |A'S| (residual in 40 digits; measured 6e-12: S reaches 1e20)."""
    import mpmath
    import scipy.linalg as la

    from modelgen.config import builtin
    from modelgen.design import lqr
    from modelgen.symbolic.linearization import linearize_numeric
    model, cfg = models.get("cart_pendulum_12"), builtin("cart_pendulum_12")
    A, B, _, _ = linearize_numeric(model, cfg.parameters)
    Q, R = cfg.Q * 1e4, cfg.R
    with pytest.raises(np.linalg.LinAlgError):
        la.solve_continuous_are(A, B, Q, R)
    K, S, E = lqr.lqr(A, B, Q, R)
    assert np.all(np.linalg.eigvals(A - B @ K).real < 0)
    with mpmath.workdps(40):
        a, b, q, r, s = (mpmath.matrix(M.tolist()) for M in (A, B, Q, R, S))
        res = float(mpmath.mnorm(a.T * s + s * a - s * b * r ** -1 * b.T * s + q, 1))
    assert res <= 1e-10 * np.abs(A.T @ S).sum(axis=0).max()
