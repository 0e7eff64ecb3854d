"""`simulate` for user models: limits from the config's [simulation] table (or from the LQR
weights' scales), initial states by state name, plots with only the panels a model has."""

import numpy as np
import pytest
from cli_runner import run_cli

from modelgen import ROOT
from modelgen.config import FALL_MULTIPLE, HOLD_FRACTION, load
from modelgen.symbolic import models

EX = ROOT / "examples"
USER_MODELS = {
    "cartpole": ["--model", str(EX / "cartpole.py"), str(EX / "cartpole.toml")],
    "acrobot": [str(EX / "acrobot.toml")],
    "reaction_wheel": ["--model", str(EX / "reaction_wheel.py"), str(EX / "reaction_wheel.toml")],
}


def run(*args, cwd=ROOT):
    return run_cli(*args, cwd=cwd)


@pytest.mark.parametrize("name", sorted(USER_MODELS))
def test_shipped_user_models_converge_from_their_start(name, tmp_path):
    """Each example starts where its [simulation] x0 says (a few degrees of tilt) and converges
    (the certified LQR level set); the plot and CSV have no ground-force columns."""
    r = run("simulate", *USER_MODELS[name], "--out", str(tmp_path / "t"))
    assert r.returncode == 0 and f"{name}: converged" in r.stdout, r.stdout + r.stderr
    header = (tmp_path / "t.csv").read_text().splitlines()[0].split(",")
    assert "grf_x" not in header and header[0] == "t"
    first = (tmp_path / "t.csv").read_text().splitlines()[1].split(",")
    tilt = {"cartpole": "theta", "acrobot": "theta1", "reaction_wheel": "theta"}[name]
    eq = {"acrobot": np.pi}.get(name, 0.0)
    assert float(first[header.index(tilt)]) - eq != 0


def test_x0_in_degrees_and_si_agree(tmp_path):
    args = USER_MODELS["reaction_wheel"]
    a = run("simulate", *args, "--x0", "theta=10deg", "--out", str(tmp_path / "a"))
    b = run("simulate", *args, "--x0", f"theta={float(np.radians(10))!r}", "--out", str(tmp_path / "b"))
    assert a.returncode == b.returncode == 0, a.stderr + b.stderr
    assert (tmp_path / "a.csv").read_text() == (tmp_path / "b.csv").read_text()
    row = (tmp_path / "a.csv").read_text().splitlines()[1].split(",")
    assert float(row[1]) == pytest.approx(np.radians(10), rel=1e-8)


def test_a_large_start_of_the_reaction_wheel_falls(tmp_path):
    """From 40 deg gravity's torque (0.63 N m) exceeds the motor's 0.5 N m: no input can hold
    it, and the run must not be reported as converged."""
    r = run("simulate", *USER_MODELS["reaction_wheel"], "--x0", "theta=40deg", "--out", str(tmp_path / "t"))
    assert r.returncode == 0 and "reaction_wheel: fell" in r.stdout, r.stdout + r.stderr


@pytest.mark.parametrize("args,fragment", [
    (USER_MODELS["acrobot"] + ["--gamma0", "3"], "--gamma0 is for the stance models; model acrobot"),
    (USER_MODELS["acrobot"] + ["--x0", "theta=3deg"], "'theta' is not a state of acrobot"),
    (USER_MODELS["acrobot"] + ["--x0", "theta1"], "expected NAME=VALUE"),
    (USER_MODELS["cartpole"] + ["--x0", "x=5deg"], "give a number in SI units (m)"),
    (["--x0", "gamma=4deg", "--gamma0", "4"], "both set gamma"),
    (["--gamma0", "nan"], "--gamma0 must be finite"),
    (["--t-final", "0.1"], "must exceed the 0.25 s settle window"),
])
def test_bad_initial_states_are_one_line(args, fragment, tmp_path):
    r = run("simulate", *args, "--out", str(tmp_path / "t"))
    assert r.returncode == 2 and fragment in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "t.csv").exists()


RW = (EX / "reaction_wheel.toml").read_text()


def _rw(simulation_table: str):
    model = _rw_model()
    head = RW.split("[simulation]")[0]
    return load(model, head + simulation_table, "rw.toml")


def _rw_model():
    return models.load_file(EX / "reaction_wheel.py")


def test_defaults_come_from_the_weights_not_the_units():
    """Without [simulation]: holds band and fall limit are fractions/multiples of Bryson's
    x_max, per coordinate (theta 0.2 rad, psi 50 rad), not one number per unit."""
    sim = _rw("").simulation
    assert sim.tol_q == pytest.approx((HOLD_FRACTION * 0.2, HOLD_FRACTION * 50.0))
    assert sim.fall_q == pytest.approx((FALL_MULTIPLE * 0.2, FALL_MULTIPLE * 50.0))
    assert sim.origin["fall_q"]["theta"].endswith("lqr.x_max") and sim.x0 == (0.0,) * 4
    # Q given as a diagonal: scale 1/sqrt(Q_ii); a zero weight has no scale (not checked)
    model = models.load_file(EX / "cartpole.py")
    text = (EX / "cartpole.toml").read_text().split("[simulation]")[0]
    sim = load(model, text, "cp.toml").simulation
    assert sim.fall_q == pytest.approx((FALL_MULTIPLE / np.sqrt(5000.0), FALL_MULTIPLE / np.sqrt(100.0)))


@pytest.mark.parametrize("table,fragment", [
    ("[simulation]\ntol_q = {phi = 0.1}\n", "'simulation.tol_q.phi': not a coordinate of reaction_wheel"),
    ("[simulation]\nfall_q = {theta = 0.01}\n", "'simulation.tol_q.theta' must be below 'simulation.fall_q.theta'"),
    ("[simulation]\nx0 = {theta = \"5 rad\"}\n", "give a number in SI units or a string like \"5 deg\""),
    ("[simulation]\nx0 = {theta_dot = \"5 deg\"}\n", "like \"5 deg/s\""),
    ("[simulation]\nt_final = -1.0\n", "'simulation.t_final' must be positive"),
    ("[simulation]\nt_final = 1e9\n", "too long"),
    ("[simulation]\nhorizon = 3.0\n", "unknown key 'simulation.horizon'"),
])
def test_bad_simulation_tables_are_refused(table, fragment):
    from modelgen.errors import InputError
    with pytest.raises(InputError) as e:
        _rw(table)
    assert fragment in str(e.value) and "\n" not in str(e.value)


def test_velocity_offsets_by_name():
    sim = _rw("[simulation]\nx0 = {theta_dot = \"10 deg/s\", psi_dot = 3.0}\n").simulation
    assert sim.x0 == pytest.approx((0.0, 0.0, np.radians(10), 3.0))


def test_minitaur_flags_are_aliases_of_x0(tmp_path):
    a = run("simulate", "--gamma0", "3", "--phi0", "-2", "--out", str(tmp_path / "a"))
    b = run("simulate", "--x0", "gamma=3deg", "--x0", "phi=-2deg", "--out", str(tmp_path / "b"))
    assert a.returncode == b.returncode == 0
    assert (tmp_path / "a.csv").read_text() == (tmp_path / "b.csv").read_text()
    assert "grf_x" in (tmp_path / "a.csv").read_text().splitlines()[0]


def _rw_double():
    from modelgen.config import load as _load
    model = _rw_model()
    return model, _load(model, RW, "rw.toml").with_scalar("double")


def test_auto_substeps_meet_their_tolerance_and_no_fewer_would():
    """choose_substeps: the returned s has the estimated error (s vs 2s) within tol and s/2
    has not. With a double controller RK4's error falls about 16x per halving (order 4):
    measured 16.1x and 15.3x from 1 to 2 to 4 substeps on the reaction wheel from 20 deg."""
    import modelgen as mg
    from modelgen import sim as S
    model, cfg = _rw_double()
    prog = S.program(model, cfg, {}, S.SimSettings.from_config(cfg))
    x0 = mg.initial_state(model, cfg, {"theta": "20 deg"})
    runs = {s: S.simulate(S.with_substeps(prog, s), x0).x for s in (1, 2, 4, 8)}
    err = {s: float(np.max(np.abs(runs[s] - runs[2 * s]) / np.maximum(1, np.abs(runs[2 * s])))) for s in (1, 2, 4)}
    assert 8 < err[1] / err[2] < 32 and 8 < err[2] / err[4] < 32
    tol = float(np.sqrt(err[2] * err[4]))  # between the errors of 2 and 4 substeps
    s, e = S.choose_substeps(prog, x0, tol)
    assert s == 4 and e == pytest.approx(err[4]) and err[2] > tol


def test_auto_substeps_from_the_config(tmp_path):
    text = RW.replace("t_final = 3.0", 't_final = 3.0\nsubsteps = "auto"\nsubstep_tol = 1e-6')
    (tmp_path / "rw.toml").write_text(text)
    r = run("simulate", "--model", str(EX / "reaction_wheel.py"), str(tmp_path / "rw.toml"), "--out", str(tmp_path / "t"))
    assert r.returncode == 0 and "RK4 substeps" in r.stdout and "<= 1e-06" in r.stdout, r.stdout + r.stderr
    bad = RW.replace("t_final = 3.0", "t_final = 3.0\nsubsteps = 0")
    (tmp_path / "bad.toml").write_text(bad)
    r = run("simulate", "--model", str(EX / "reaction_wheel.py"), str(tmp_path / "bad.toml"))
    assert r.returncode == 2 and "'simulation.substeps' must be an integer in [1, 64]" in r.stderr
