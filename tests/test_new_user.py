"""What a new user hit (issue 22, sections 2-3): each is one clear line, exit 2, nothing written."""
import os

import pytest

from cli_runner import run_cli
from modelgen import ROOT

BASE = (ROOT / "examples" / "minitaur.toml").read_text()
NO_UNITS = '''import sympy as sp
from modelgen.model import Model, Parameter, dot
th = sp.Symbol("theta", real=True)
m, l, g = sp.symbols("m l g", positive=True)
u = sp.Symbol("u", real=True)
MODEL = Model(name="bare", coordinates=(th,), parameters=(Parameter(m, "kg", "mass"), Parameter(l, "m", "length"),
              Parameter(g, "m/s^2", "gravity")), inputs=(u,), kinetic=m * l**2 * dot(th)**2 / 2,
              potential=m * g * l * sp.cos(th), power=u * dot(th), equilibrium=((th, sp.Integer(0)), (u, sp.Integer(0))))
'''
NO_UNITS_CONFIG = '''model = "bare"
[parameters]
m = 1.0
l = 1.0
g = 9.81
[lqr]
Q_diag = [10.0, 1.0]
R_diag = [1.0]
[firmware]
rate_hz = 100.0
scalar = "double"
prefix = "bare"
u_min = [-50.0]
u_max = [50.0]
'''


def one_line(r, *fragments):
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    for f in fragments:
        assert f in r.stderr, r.stderr


def test_an_empty_out_is_refused(tmp_path):
    """`build --out ''` wrote into the current directory; the README says it is refused."""
    r = run_cli("build", "--out", "", cwd=tmp_path)
    one_line(r, "--out: an empty path")
    assert list(tmp_path.iterdir()) == []


def test_the_simulators_prefix_is_reserved(tmp_path):
    """prefix = "mg_plant" clashed with the simulator's plant header (an internal error)."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(BASE.replace('prefix = "minitaur"', 'prefix = "mg_plant"'))
    one_line(run_cli("build", str(cfg), "--out", str(tmp_path / "o")), "'firmware.prefix' 'mg_plant' is reserved")
    assert not (tmp_path / "o").exists()


def test_workers_are_bounded():
    most = 4 * (os.cpu_count() or 1)
    one_line(run_cli("study", "table1", "--workers", "100000"), f"at most {most}")


def test_degrees_without_units_name_the_fix(tmp_path):
    """--x0 theta=5deg on a model without coordinate_units said "(SI)"; it names the fix."""
    (tmp_path / "bare.py").write_text(NO_UNITS)
    (tmp_path / "bare.toml").write_text(NO_UNITS_CONFIG)
    r = run_cli("simulate", "bare.toml", "--model", "bare.py", "--x0", "theta=5deg", "--out", "t", cwd=tmp_path)
    one_line(r, "declares no unit for theta", "coordinate_units")


def test_a_relative_xdg_cache_home_is_ignored(tmp_path, monkeypatch):
    """The XDG spec: a relative $XDG_CACHE_HOME is invalid and ignored (it was used, relative to
    whatever directory the command ran in)."""
    from modelgen.sim import cache
    monkeypatch.delenv("MODELGEN_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/cache")
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    assert cache.cache_dir() == tmp_path / ".cache" / "modelgen"
    assert not (tmp_path / "relative").exists()
