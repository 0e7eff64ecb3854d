"""Model-file mistakes: one line naming the file and the problem, exit status 2, nothing
written (the README's promise for every bad input)."""
import sys

import pytest
from cli_runner import run_cli

from modelgen import ROOT

HEAD = '''import sympy as sp
from modelgen.symbolic.model import Model, Parameter, dot
th, x = sp.symbols("theta x", real=True)
m, l, g = sp.symbols("m l g", positive=True)
u = sp.Symbol("u", real=True)
'''
GOOD = dict(
    coordinates="(th,)", parameters='(Parameter(m, "kg", ""), Parameter(l, "m", ""), Parameter(g, "m/s^2", ""))',
    inputs="(u,)", kinetic="m * l**2 / 2 * dot(th)**2", potential="m * g * l * sp.cos(th)", power="u * dot(th)",
    equilibrium="((th, 0), (u, 0))")
CONFIG = '''[parameters]
m = 1.0
l = 0.5
g = 9.81
[lqr]
Q_diag = [{q}]
R_diag = [1.0]
[firmware]
rate_hz = 1000.0
scalar = "double"
prefix = "pend"
u_min = [-10.0]
u_max = [10.0]
'''


def model_file(**changes):
    fields = {**GOOD, **changes}
    body = ", ".join(f"{k}={v}" for k, v in fields.items() if v is not None)
    return HEAD + f'MODEL = Model(name="pend", {body})\n'


CASES = {
    "bare symbols as parameters": (dict(parameters="(m, l, g)"), "parameters must be Parameter(symbol, unit, description)"),
    "no equilibrium": (dict(equilibrium=None), "no equilibrium"),
    "equilibrium without the input": (dict(equilibrium="((th, 0),)"), "equilibrium gives no value for u"),
    "equilibrium with a free symbol": (dict(equilibrium="((th, 0), (u, sp.Symbol('k')))"),
                                       "equilibrium value of u uses k, which are not parameters"),
    "no inputs": (dict(inputs="()", power="0"), "needs at least one input"),
    "kinetic energy quartic": (dict(kinetic="m * l**2 / 2 * dot(th)**4"), "kinetic energy is not quadratic"),
    "energy not an expression": (dict(kinetic="[1, 2]"), "kinetic must be a sympy expression"),
    "not an equilibrium": (dict(equilibrium="((th, 1), (u, 0))"), "not an equilibrium"),
    "coordinate units miscounted": (dict(coordinate_units='("rad", "m")'), "coordinate_units has 2 entries for 1"),
    "a coordinate without inertia": (dict(coordinates="(th, x)", power="u * dot(th)",
                                          equilibrium="((th, 0), (x, 0), (u, 0))"),
                                     "mass matrix at the equilibrium is singular"),
}


def run(*args, cwd=ROOT):
    return run_cli(*args, cwd=cwd)


def one_line(r, *fragments):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    for f in fragments:
        assert f in lines[0], (f, lines[0])


@pytest.mark.parametrize("case", sorted(CASES))
def test_model_file_mistakes(case, tmp_path):
    changes, fragment = CASES[case]
    path = tmp_path / "pend.py"
    path.write_text(model_file(**changes))
    n = 2 if "x" in changes.get("coordinates", "") else 1
    cfg = tmp_path / "pend.toml"
    cfg.write_text(CONFIG.format(q=", ".join(["1.0"] * 2 * n)))
    out = tmp_path / "out"
    r = run("build", "--model", str(path), str(cfg), "--out", str(out))
    one_line(r, fragment)
    assert not out.exists()


def test_the_good_model_builds(tmp_path):
    """The base of the cases above is fine: each case fails for its own mistake."""
    (tmp_path / "pend.py").write_text(model_file())
    (tmp_path / "pend.toml").write_text(CONFIG.format(q="1.0, 1.0"))
    r = run("build", "--model", str(tmp_path / "pend.py"), str(tmp_path / "pend.toml"), "--out", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "o" / "pend.h").is_file()


def test_sys_exit_in_a_model_file_is_an_error(tmp_path):
    (tmp_path / "quit.py").write_text("import sys\nsys.exit(0)\n")
    (tmp_path / "pend.toml").write_text(CONFIG.format(q="1.0, 1.0"))
    r = run("build", "--model", str(tmp_path / "quit.py"), str(tmp_path / "pend.toml"), "--out", str(tmp_path / "o"))
    one_line(r, "quit.py", "called sys.exit(0)")
    assert not (tmp_path / "o").exists()


def test_a_model_file_must_be_python(tmp_path):
    (tmp_path / "pend.txt").write_text(model_file())
    (tmp_path / "pend.toml").write_text(CONFIG.format(q="1.0, 1.0"))
    r = run("build", "--model", str(tmp_path / "pend.txt"), str(tmp_path / "pend.toml"))
    one_line(r, "pend.txt", "ending in .py")
    r = run("verify", "--model", str(tmp_path / "pend.txt"))
    one_line(r, "ending in .py")


def test_mass_error_needs_a_mass_parameter(tmp_path):
    ex = ROOT / "examples"
    r = run("simulate", "--model", str(ex / "reaction_wheel.py"), str(ex / "reaction_wheel.toml"), "--mass-error", "5",
            "--out", str(tmp_path / "t"))
    one_line(r, "--mass-error perturbs parameter 'm'; model reaction_wheel has none")


def test_report_without_the_emulator_names_the_extra(monkeypatch):
    from modelgen.codegen import firmware
    from modelgen.config import builtin
    from modelgen.errors import InputError
    from modelgen.symbolic import models
    monkeypatch.setitem(sys.modules, "unicorn", None)  # import unicorn -> ImportError
    with pytest.raises(InputError, match=r"pip install 'modelgen\[firmware\]'"):
        firmware.resource_report(models.get("minitaur"), builtin("minitaur"), "")
