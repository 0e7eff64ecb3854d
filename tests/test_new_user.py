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
    from modelgen import cache
    monkeypatch.delenv("MODELGEN_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/cache")
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    assert cache.cache_dir() == tmp_path / ".cache" / "modelgen"
    assert not (tmp_path / "relative").exists()


@pytest.mark.parametrize("cmd", [["build"], ["simulate"], ["study", "table1", "--grid", "3"]])
def test_unusable_output_paths_are_one_line(cmd, tmp_path):
    """--out under /proc, with a component that is a file, or with a name longer than the file
    system allows: one line, exit 2 (they were internal errors for simulate and study)."""
    (tmp_path / "f").write_text("a file\n")
    for out in ("/proc/x/y", str(tmp_path / "f" / "x"), str(tmp_path / ("a" * 300) / "x")):
        r = run_cli(*cmd, "--out", out, cwd=tmp_path)
        assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, \
            (out, r.stderr)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]


def test_a_tiny_plant_constant_is_refused():
    """--plant I_b=1e-300 made the plant header's constants infinite (an internal error)."""
    one_line(run_cli("simulate", "--plant", "I_b=1e-300"), "plant parameter I_b = 1e-300", "[1e-100, 1e+100]")


def test_a_target_that_is_a_directory_stops_the_build_before_any_rename(tmp_path):
    """With OUT/report.json a directory the build replaced minitaur.h before failing; now every
    target is checked first and nothing changes."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "minitaur.h").write_text("previous header\n")
    (out / "report.json").mkdir()
    one_line(run_cli("build", "--out", str(out)), "report.json: exists and is not a regular file")
    assert (out / "minitaur.h").read_text() == "previous header\n"
    assert sorted(p.name for p in out.iterdir()) == [".modelgen.lock", "minitaur.h", "report.json"]


def test_a_write_cut_short_leaves_no_temporary(tmp_path):
    """Under `ulimit -f` (RLIMIT_FSIZE 8 KiB: the header is larger) a write fails with EFBIG: one
    line, exit 2, and no .modelgen-tmp-* left (the temporary whose write failed is removed too)."""
    import resource
    import subprocess
    import sys

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (8192, 8192))
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "modelgen.cli", "build", "--out", str(out)], cwd=ROOT,
                       capture_output=True, text=True, preexec_fn=limit)
    assert r.returncode == 2 and "cannot write output" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert [p.name for p in out.iterdir() if p.name.startswith(".modelgen-tmp-")] == []
    assert not (out / "minitaur.h").exists()


@pytest.mark.parametrize("args,fragment", [(["--phi0", "1e308"], "outside the supported magnitudes"),
                                           (["--phi0", "400"], "more than a full turn"),
                                           (["--x0", "gamma=-361deg"], "more than a full turn")])
def test_absurd_initial_angles_are_refused(args, fragment, tmp_path):
    """--phi0 1e308 was accepted ("fell at t = 0")."""
    one_line(run_cli("simulate", *args, "--out", str(tmp_path / "s")), fragment)
    assert list(tmp_path.iterdir()) == []


def test_schedule_values_must_stay_distinct_in_float(tmp_path):
    """0.2 and 0.2 + 1 ulp (double) gave a float table {0.2f, 0.2f, ...}."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(BASE + '\n[schedule]\nparameter = "delta"\nvalues = [0.17, 0.2, 0.20000000000000004]\n')
    one_line(run_cli("build", str(cfg), "--out", str(tmp_path / "o")), "are not distinct in the float header")


def test_examples_are_copied_for_an_installed_user(tmp_path):
    """`modelgen examples DIR` gives an installed user the README's examples/ paths: every
    shipped model, config and the firmware, byte for byte; a build from the copy works; an
    existing DIR is never overwritten."""
    from modelgen.about import EXAMPLES
    r = run_cli("examples", "ex", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    shipped = sorted(p.relative_to(EXAMPLES) for p in EXAMPLES.rglob("*") if p.is_file()
                     and "__pycache__" not in p.parts and "build" not in p.parts)
    copied = sorted(p.relative_to(tmp_path / "ex") for p in (tmp_path / "ex").rglob("*") if p.is_file())
    assert copied == shipped and all((tmp_path / "ex" / f).read_bytes() == (EXAMPLES / f).read_bytes() for f in shipped)
    r = run_cli("build", "ex/cartpole.toml", "--model", "ex/cartpole.py", "--out", "g", cwd=tmp_path)
    assert r.returncode == 0 and (tmp_path / "g" / "cartpole.h").is_file(), r.stderr
    one_line(run_cli("examples", "ex", cwd=tmp_path), "exists", "never overwrites")


ROTOR = NO_UNITS.replace("potential=m * g * l * sp.cos(th)", "potential=sp.Integer(0) * g").replace(
    "(u, sp.Integer(0))))", "(u, sp.Integer(0))), coordinate_units=(\"rad\",))")
ROTOR_CONFIG = NO_UNITS_CONFIG.replace("Q_diag = [10.0, 1.0]\nR_diag = [1.0]", "Q_diag = [1.0, 1.0]\nR_diag = [100.0]") + \
    '[simulation]\nx0 = {theta = "5 deg"}\ntol_q = {theta = 0.01}\nfall_q = {theta = 1.0}\n'


def test_the_default_horizon_follows_the_closed_loop(tmp_path):
    """A rotor under light weights (slowest closed-loop pole -0.23 1/s: a 4.4 s time constant) ran
    the fixed 2 s; without a horizon from the config or --t-final, simulate runs 5 slowest time
    constants (from scipy's CARE here) plus the settle window, and says so."""
    import numpy as np
    import scipy.linalg as la
    (tmp_path / "rotor.py").write_text(ROTOR)
    (tmp_path / "rotor.toml").write_text(ROTOR_CONFIG)
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [1.0]])  # m l^2 = 1
    S = la.solve_continuous_are(A, B, np.eye(2), np.array([[100.0]]))
    tau = 1 / np.min(np.abs(np.linalg.eigvals(A - B @ (B.T @ S / 100.0)).real))
    want = 5 * tau + 0.25
    r = run_cli("simulate", "rotor.toml", "--model", "rotor.py", "--out", "s", cwd=tmp_path)
    assert r.returncode == 0 and "converged" in r.stdout and f"horizon {want:g} s" in r.stdout, (r.stdout, r.stderr)
    assert len((tmp_path / "s.csv").read_text().splitlines()) == round(want * 100) + 1
    short = run_cli("simulate", "rotor.toml", "--model", "rotor.py", "--out", "s2", "--t-final", "2", cwd=tmp_path)
    assert short.returncode == 0 and "horizon" not in short.stdout  # an explicit horizon is kept
    assert len((tmp_path / "s2.csv").read_text().splitlines()) == 201


def test_progress_on_a_terminal_has_the_total_and_an_eta_and_a_log_gets_lines():
    """On a terminal: tqdm's bar over the steps with the total and the remaining time; elsewhere
    one line per finished step with the count so far."""
    import io
    from modelgen.progress import Progress

    class Terminal(io.StringIO):
        def isatty(self):
            return True
    tty = Terminal()
    p = Progress(stream=tty, label="modelgen reproduce")
    p.steps(4)
    p(250)
    p.step("table1")
    p.done()
    text = tty.getvalue()
    assert "1/4 study" in text and "<" in text and "table1 done" in text  # [elapsed<remaining]
    log = io.StringIO()
    p = Progress(stream=log, label="modelgen reproduce")
    p.steps(2)
    p(10)
    p.step("table1")
    p.step("table2")
    lines = log.getvalue().splitlines()
    assert [l.split(" (")[0] for l in lines] == ["modelgen reproduce: table1 done", "modelgen reproduce: table2 done"]
    assert "(1/2," in lines[0] and "(2/2," in lines[1] and "10 trajectories" in lines[1]


def test_simulate_says_where_it_writes_by_default():
    """`simulate` without --out writes ./simulation.png and .csv: its --help says so."""
    r = run_cli("simulate", "--help")
    assert r.returncode == 0 and "./simulation.png" in " ".join(r.stdout.split())
