"""`modelgen verify` for any model: the generic checks run, the paper's are skipped with the
reason, and each generic check fails on a broken derivation or header."""

import numpy as np
import pytest
from cli_runner import run_cli

from modelgen import ROOT, verify
from modelgen.config import load
from modelgen.symbolic import models

EX = ROOT / "examples"


def run(*args, cwd=ROOT):
    return run_cli(*args, cwd=cwd)


def test_user_model_gets_every_generic_check(tmp_path):
    r = run("verify", str(EX / "reaction_wheel.toml"), "--model", str(EX / "reaction_wheel.py"), cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    lines = r.stdout.splitlines()
    passed = [ln for ln in lines if ln.startswith("PASS")]
    skipped = [ln for ln in lines if ln.startswith("SKIP")]
    assert len(passed) == 6 and len(skipped) == 2 and len(lines) == 8
    for fragment in ("equilibrium", "energy balance", "positive definite", "CasADi", "central differences",
                     "self-test"):
        assert any(fragment in ln for ln in passed), fragment
    assert all("(" in ln and ln.endswith(")") for ln in skipped)  # each with its reason


def test_without_a_config_the_numeric_checks_say_why(tmp_path):
    r = run("verify", "--model", str(EX / "reaction_wheel.py"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "SKIP  the generated C (finite differences, self-test)  (no config: give a CONFIG)" in r.stdout
    assert "no parameter values" in r.stdout


def test_config_for_another_model_is_refused():
    r = run("verify", str(EX / "acrobot.toml"), "--model", "minitaur")
    assert r.returncode == 2 and "config is for model acrobot, not minitaur" in r.stderr


def test_energy_balance_catches_a_wrong_h(monkeypatch):
    """Drop 1 % of the gravity term of h: the identity no longer holds."""
    import dataclasses

    import sympy as sp

    from modelgen.symbolic import mechanics
    model = models.get("acrobot")
    good = mechanics.derive_implicit(model)
    assert verify.energy_balance(model)[1]
    g = model.symbol("g")
    bad = dataclasses.replace(good, h=sp.ImmutableMatrix(good.h.subs(g, g * sp.Rational(99, 100))))
    monkeypatch.setattr(verify, "derive_implicit", lambda m: bad)
    ok, detail = verify.energy_balance(model)[1:]
    assert not ok and "residual" in detail


def test_c_checks_catch_a_wrong_linearization(monkeypatch):
    """The finite-difference check compares the C with the symbolic A, B: 1 % on A fails it."""
    from modelgen.symbolic import linearization
    model = models.get("acrobot")
    cfg = load(model, (EX / "acrobot.toml").read_text(), "acrobot.toml")
    fd, st = verify.c_checks(model, cfg)
    assert fd[1] and st[1]
    real = linearization.linearize

    class Scaled:
        def __init__(self, lin):
            self.lin = lin

        def numeric(self, values):
            A, B, x, u = self.lin.numeric(values)
            return A * 1.01, B, x, u

    monkeypatch.setattr(linearization, "linearize", lambda m: Scaled(real(m)))
    fd, _ = verify.c_checks(model, cfg)
    assert fd[1] is False


def test_other_models_do_not_build_into_the_minitaur_directory(tmp_path):
    """Without --out an installed build of another model goes to generated/<prefix>/."""
    r = run("build", str(EX / "acrobot.toml"), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    if (ROOT / "generated" / "acrobot").exists():  # running in the checkout: the checkout's generated/
        out = ROOT / "generated" / "acrobot"
        assert (out / "acrobot.h").is_file() and "generated/acrobot/" in r.stdout
        import shutil
        shutil.rmtree(out)
    assert not (ROOT / "generated" / "acrobot.h").exists()
    r = run("build", "--check")
    assert r.returncode == 0, r.stderr  # the Minitaur's report.json untouched


@pytest.mark.parametrize("scalar", ["double"])
def test_fd_tolerance_has_margin_over_the_measured_error(scalar):
    """The FD check's tolerance is at most 20x above the error it sees on the shipped models."""
    errs = []
    for name in ("minitaur", "acrobot"):
        model = models.get(name)
        fd = verify.c_checks(model, verify.default_config(model))[0]
        errs.append(float(fd[2].split()[-1]))
    assert max(errs) < verify.FD_TOL and verify.FD_TOL <= 20 * max(max(errs), 5e-11)
    assert np.all(np.isfinite(errs))
