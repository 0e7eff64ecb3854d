"""`modelgen verify` and `modelgen derive`: exit codes, JSON that sympify parses back."""
import json

import sympy as sp
from cli_runner import run_cli

from modelgen.cli import main
from modelgen.symbolic import paper


def run(*args):
    return run_cli(*args)


def test_verify_all_pass_for_every_builtin_model():
    for name in ("minitaur", "acrobot", "lemma_acrobot"):
        r = run("verify", "--model", name)
        assert r.returncode == 0, r.stdout + r.stderr
        lines = r.stdout.strip().splitlines()
        assert lines and all(line.startswith(("PASS", "SKIP")) for line in lines)
    minitaur = run("verify").stdout.strip().splitlines()
    assert len(minitaur) == 11 and all(line.startswith("PASS") for line in minitaur)
    r = run("verify", "examples/cartpole.toml", "--model", "examples/cartpole.py")  # a user model and its config
    assert r.returncode == 0 and "PASS  A, B = CasADi AD" in r.stdout and "FAIL" not in r.stdout, r.stdout + r.stderr


def test_derive_json_parses_back_to_the_paper(capsys):
    assert main(["derive", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["coordinates"] == ["l", "gamma", "phi"]
    assert data["velocities"] == ["l_dot", "gamma_dot", "phi_dot"]
    assert data["parameters"] == ["m", "I_b", "L", "g", "L1", "L2", "delta"]
    assert data["inputs"] == ["F", "tau"]
    names = {s.name: s for s in vars(paper).values() if isinstance(s, sp.Symbol)}
    parse = lambda s: sp.sympify(s, locals=names)
    M = sp.Matrix([[parse(e) for e in row] for row in data["M"]])
    h = sp.Matrix([parse(e) for e in data["h"]])
    Q = sp.Matrix([parse(e) for e in data["Q"]])
    qdd = sp.Matrix([paper.l_ddot, paper.gamma_ddot, paper.phi_ddot])
    for i, (lhs, rhs) in enumerate(paper.EQUATIONS_OF_MOTION):
        assert sp.simplify((M * qdd + h - Q)[i] - (lhs - rhs)) == 0
    A_ref, B_ref = paper.linearization()
    A = sp.Matrix([[parse(e) for e in row] for row in data["A"]])
    B = sp.Matrix([[parse(e) for e in row] for row in data["B"]])
    assert (A - A_ref).applyfunc(sp.simplify) == sp.zeros(6, 6)
    assert (B - B_ref).applyfunc(sp.simplify) == sp.zeros(6, 2)
    assert {k: parse(v) for k, v in data["equilibrium"].items()} == {
        "l": paper.delta, "gamma": 0, "phi": sp.pi / 2, "F": paper.m * paper.g, "tau": 0}


def test_derive_text_and_latex():
    r = run("derive", "--model", "acrobot")
    assert r.returncode == 0 and "theta1_ddot" in r.stdout
    r = run("derive", "--latex")
    assert r.returncode == 0 and "\\ddot{\\gamma}" in r.stdout and "_dot" not in r.stdout


def test_bad_model_and_option_one_line_exit_2():
    for args in (["verify", "--model", "nonesuch"], ["derive", "--bogus"], ["frobnicate"],
                 ["derive", "--model", "missing_file.py"]):
        r = run(*args)
        assert r.returncode == 2, args
        assert r.stdout == "" and len(r.stderr.strip().splitlines()) == 1, (args, r.stderr)
        assert "Traceback" not in r.stderr
