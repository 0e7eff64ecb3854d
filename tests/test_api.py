"""The Python API (`import modelgen`): lazy, documented, the same results as the CLI."""
import subprocess
import sys

import numpy as np
import pytest
import scipy.linalg as sl

import modelgen as mg
from modelgen import ROOT


def test_import_is_light_and_names_are_documented():
    r = subprocess.run([sys.executable, "-c", "import modelgen, sys; print('sympy' in sys.modules)"],
                       capture_output=True, text=True, cwd="/")
    assert r.stdout.strip() == "False", r.stderr
    for name in mg.__all__:
        if name != "__version__":
            obj = getattr(mg, name)
            assert obj.__doc__, name
    import importlib
    for module in ("build", "verify", "lqr", "model", "sim", "studies", "config", "design", "codegen", "symbolic",
                   "report", "output"):  # API names never shadow a submodule
        assert importlib.import_module(f"modelgen.{module}").__name__ == f"modelgen.{module}"


@pytest.mark.slow
def test_the_api_demo_runs(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "examples" / "api_demo.py"), str(tmp_path)], capture_output=True,
                       text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "from theta = 5 deg: converged" in r.stdout
    assert (tmp_path / "rw.h").is_file() and (tmp_path / "report.json").is_file()


def test_config_from_dict_equals_config_from_toml():
    model = mg.load_model(ROOT / "examples" / "reaction_wheel.py")
    text = (ROOT / "examples" / "reaction_wheel.toml").read_text()
    a = mg.load_config(model, ROOT / "examples" / "reaction_wheel.toml")
    b = mg.load_config(model, text)
    import tomllib
    c = mg.load_config(model, tomllib.loads(text))
    for x in (b, c):
        assert x.parameters == a.parameters and np.array_equal(x.Q, a.Q) and np.array_equal(x.R, a.R)
        assert x.simulation.fall_q == a.simulation.fall_q and x.simulation.x0 == a.simulation.x0
    # the header differs only in the provenance lines (config path and hash)
    ha, hc = mg.header(model, a).splitlines(), mg.header(model, c).splitlines()
    diff = [(p, q) for p, q in zip(ha, hc) if p != q]
    assert len(ha) == len(hc) and 0 < len(diff) <= 3 and all("CONFIG" in p or "config" in p for p, _ in diff)


def test_bad_dict_is_one_line():
    model = mg.load_model("minitaur")
    with pytest.raises(mg.InputError, match=r"missing table \[lqr\]") as e:
        mg.load_config(model, {"parameters": {}, "firmware": {}})
    assert "\n" not in str(e.value)


def test_design_matches_scipy_riccati():
    """The API's linearization with modelgen.design.lqr.lqr against scipy's CARE directly."""
    from modelgen.design.lqr import lqr
    model = mg.load_model("acrobot")
    cfg = mg.load_config(model)
    A, B, _, _ = mg.linearize(model).numeric(cfg.parameters)
    K, S, E = lqr(A, B, cfg.Q, cfg.R)
    P = sl.solve_continuous_are(A, B, cfg.Q, cfg.R)
    assert np.allclose(S, P, rtol=1e-9, atol=1e-9) and np.allclose(K, np.linalg.solve(cfg.R, B.T @ P), rtol=1e-9)
    assert np.all(np.real(E) < 0)


def test_simulate_and_checks():
    model = mg.load_model("acrobot")
    cfg = mg.load_config(model)
    tr = mg.simulate(model, cfg, x0={"theta1": "3 deg"})
    assert tr.outcome == "converged" and tr.x[0, 0] == pytest.approx(np.pi + np.radians(3))
    assert mg.simulate(model, cfg, x0={"theta1": "60 deg"}).outcome == "fell"
    results = mg.checks(model)
    assert results and all(ok is not False for _, ok, _ in results)
    assert any(ok is None and "paper-specific" in why for _, ok, why in results)


def test_version_flag():
    r = subprocess.run([sys.executable, "-m", "modelgen.cli", "--version"], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0 and r.stdout.strip() == f"modelgen {mg.__version__}"


def test_linearize_numeric_is_the_symbolic_linearization_in_numbers():
    """mg.linearize_numeric against the symbolic A, B evaluated (3 coordinates: the same path) and,
    for the 4-link cart pendulum (the numeric path), against CasADi's AD of the forward dynamics:
    within 1e-9 relative (measured 1e-15)."""
    model = mg.load_model("minitaur")
    cfg = mg.load_config(model)
    A, B, x_eq, u_eq = mg.linearize_numeric(model, cfg.parameters)
    A2, B2, _, _ = mg.linearize(model).numeric(cfg.parameters)
    assert np.array_equal(A, A2) and np.array_equal(B, B2)
    from modelgen.config import builtin
    m4 = mg.load_model("cart_pendulum_4")
    c4 = builtin("cart_pendulum_4")
    A, B, x_eq, u_eq = mg.linearize_numeric(m4, c4.parameters)
    from modelgen.symbolic.numerics import casadi_model
    cm = casadi_model(m4)
    A2, B2 = cm.jacobians(x_eq, u_eq, [c4.parameters[k] for k in cm.parameter_names])
    assert np.abs(A - A2).max() <= 1e-9 * np.abs(A2).max() and np.abs(B - B2).max() <= 1e-9 * np.abs(B2).max()
