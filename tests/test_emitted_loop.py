"""What is simulated is what is flashed (issue 20): the simulator runs <prefix>_controller_step,
and every build checks the sampled loop it emits (design.loop) with the header's estimator.

The linear analysis is checked against the header's controller step run by its Python reference
around upright (independent code: the reference is held to the C by the fault-contract tests),
and against the nonlinear simulation of the C step for every estimator kind and shipped config.
"""
import dataclasses

import numpy as np
import pytest

from modelgen.codegen.reference import ControllerStep, StepDesign
from modelgen.config import builtin, load, load_for
from modelgen.design.controller import design_controller
from modelgen.design.loop import check_loop, loop_matrix
from modelgen.errors import InputError
from modelgen.sim import SimSettings, initial_state, program, simulate
from modelgen.symbolic import models


def with_kind(cfg, kind):
    if kind == cfg.estimator.kind:
        return cfg
    est = dataclasses.replace(cfg.estimator, kind=kind, pitch_filter_tau=1.0 if kind == "gyro" else 0.0,
                              process_noise=(cfg.estimator.process_noise or (1.0, 10.0, 10.0)) if kind == "kalman"
                              else None)
    return dataclasses.replace(cfg, estimator=est)


def step_design(model, cfg):
    design = design_controller(model, cfg)
    return design.lqr, StepDesign.from_design(design)


# every shipped config (the user-model examples with their model files), every estimator kind
CASES = [("examples/minitaur.toml", k) for k in ("differences", "gyro", "kalman")] + [
    ("examples/minitaur_robust.toml", "kalman"), ("examples/minitaur_legs.toml", "differences"),
    ("examples/acrobot.toml", "differences"), ("examples/cartpole.toml", "differences"),
    ("examples/reaction_wheel.toml", "differences")]


def _case(path, kind):
    from modelgen import ROOT
    model_file = ROOT / path.replace(".toml", ".py")
    model, cfg = load_for(str(ROOT / path), str(model_file) if model_file.is_file() else None)
    return model, with_kind(cfg, kind)


@pytest.mark.parametrize("path,kind", CASES, ids=[f"{p.split('/')[-1][:-5]}-{k}" for p, k in CASES])
def test_loop_matrix_is_the_reference_step_linearized(path, kind):
    """The loop matrix against the closed loop of the plant's exact ZOH (Ad, Bd) and the header's
    controller step (its Python reference, double) fed the readings of x_eq + e x (motor angles
    through the 5-bar, the pitch, the gyro's rate) and acting through the 5-bar at the true l:
    from a seeded estimator, 30 ticks at e = 1e-6 agree with the matrix's to 5e-7 of the state's
    size (measured at most 5.6e-8, acrobot; 10x smaller at e = 1e-5 where rounding matters less:
    the step is smooth there and second-order terms are e relative)."""
    model, cfg = _case(path, kind)
    d, sd = step_design(model, cfg)
    A = loop_matrix(sd, d.Ad, d.Bd)
    n, nx = sd.n, 2 * sd.n
    rng = np.random.default_rng(3)
    e = 1e-6
    dx = rng.normal(size=nx) * e
    dx[n:] = 0.0   # seeded at rest: the step starts with zero rates
    ref = ControllerStep(sd)

    def reading(x):
        if sd.leg is None:
            return x[:n]
        th = np.ravel(sd.leg.inverse_numeric(x[0], x[1], x[2]))
        return np.r_[th, x[2], [x[n + 2]] if sd.gyro else []]

    def delivered(x, out):
        if sd.leg is None:
            return out
        return np.ravel(sd.leg.virtual_inputs_numeric(out[0], out[1], x[0])) * sd.legs

    x = sd.x_eq + dx
    out, _ = ref.step(reading(x))   # the seed tick
    # the matrix's memory after the seed: what the step stored, in deviations
    if kind == "kalman":
        z = ref.xhat.copy()
    elif kind == "gyro":
        z = np.r_[ref.q_prev - sd.x_eq[:n], ref.v, ref.gyro_prev - sd.x_eq[n + 2]]
    else:
        z = np.r_[ref.q_prev - sd.x_eq[:n], ref.v]
    s = np.r_[d.Ad @ dx + d.Bd @ (delivered(x, out) - sd.u_eq), z]
    x = sd.x_eq + s[:nx]
    for k in range(30):
        out, st = ref.step(reading(x))
        assert st == 0, st
        x = sd.x_eq + d.Ad @ (x - sd.x_eq) + d.Bd @ (delivered(x, out) - sd.u_eq)
        s = A @ s
        assert np.max(np.abs((x - sd.x_eq) - s[:nx])) <= 5e-7 * np.max(np.abs(s[:nx])), k


def test_length_coupling_is_the_5bar_differentiated():
    """The Kalman loop's force error per metre of leg-length estimate: the torques formed for
    u_eq at l0, delivered at l0 +- h (central difference of the numeric 5-bar maps, h = 1e-6 m),
    within 1e-6 relative. (With the shipped filters the estimated l follows the encoders' to
    about 1e-10, so the loop test above cannot see this term; this checks it on its own.)"""
    from modelgen.design.loop import length_coupling
    model, cfg = _case("examples/minitaur.toml", "kalman")
    d, sd = step_design(model, cfg)
    c = length_coupling(sd, sd.u_eq)
    l0, h = sd.x_eq[0], 1e-6
    M = np.array([np.ravel(sd.leg.motor_torques_numeric(F, tau, l0, legs=sd.legs)) for F, tau in ((1, 0), (0, 1))]).T
    mt = M @ sd.u_eq
    V = lambda l: np.ravel(sd.leg.virtual_inputs_numeric(mt[0], mt[1], l)) * sd.legs
    want = (V(l0 + h) - V(l0 - h)) / (2 * h)
    assert np.abs(want).max() > 1.0  # tens of N per metre: not a vanishing term
    assert np.max(np.abs(c - want)) <= 1e-6 * np.abs(want).max()


def test_gyro_estimator_stable_with_default_weights_and_the_old_one_was_not():
    """The issue's case: [estimator] kind = "gyro" on the default weights. The header's estimator
    gives a stable loop; the previous one (phi' from the gyro, gamma' = beta' differenced + gyro,
    written out here) has a spectral radius of about 5.2, as the issue measured."""
    model, cfg = _case("examples/minitaur.toml", "gyro")
    d, sd = step_design(model, cfg)
    assert check_loop(sd, d.Ad, d.Bd).spectral_radius < 1
    a, r, dt, b, K = sd.alpha, sd.rate, 1 / sd.rate, sd.pitch_b, sd.K

    def old_tick(s):
        x, (lp, bp, pe, vl, vb) = s[:6], s[6:]
        l, beta, phi, gyro = x[0], x[1] - x[2], x[2], x[5]
        pe = b * (pe + gyro * dt) + (1 - b) * phi
        vl, vb = vl + a * ((l - lp) * r - vl), vb + a * ((beta - bp) * r - vb)
        xh = np.array([l, beta + pe, pe, vl, vb + gyro, gyro])
        return np.r_[d.Ad @ x + d.Bd @ (-K @ xh), l, beta, pe, vl, vb]
    old = np.column_stack([old_tick(c) for c in np.eye(11)])
    assert 5.0 < np.max(np.abs(np.linalg.eigvals(old))) < 5.4


def gyro_config_text(base_text):
    return base_text.replace("[simulation]", '[estimator]\nkind = "gyro"\n\n[simulation]', 1)


@pytest.mark.parametrize("path,kind", CASES, ids=[f"{p.split('/')[-1][:-5]}-{k}" for p, k in CASES])
@pytest.mark.slow
def test_linear_analysis_agrees_with_the_nonlinear_c_step(path, kind):
    """Stable by analysis converges from a small offset in the simulation of the C step (exact
    readings). The same config with the paper's reduced gains (capped derivative gains) is
    unstable by analysis, barely (spectral radius 1.0001: growth sigma = ln(rho) / dt, about
    0.11 1/s, at 0.5 Hz): its oscillation's peak grows over 4 s by exp(4 sigma) in the
    nonlinear simulation too (within 15 %; measured 1.70 against 1.54-1.77 over the windows)."""
    model, cfg = _case(path, kind)
    d, sd = step_design(model, cfg)
    assert check_loop(sd, d.Ad, d.Bd).stable
    x0 = initial_state(model, cfg)
    x0 = sd.x_eq + 0.25 * (x0 - sd.x_eq)   # a quarter of the config's start: small
    tr = simulate(program(model, cfg, settings=SimSettings(t_final=3.0)), x0)
    assert tr.outcome == "converged", tr.outcome
    if cfg.derivative_gain_cap is not None and kind == "differences":
        capped = dataclasses.replace(cfg, apply_cap=True, allow_unstable=True)
        d2, sd2 = step_design(model, capped)
        lc = check_loop(sd2, d2.Ad, d2.Bd)
        assert not lc.stable
        sigma = np.log(lc.spectral_radius) / cfg.dt
        tr = simulate(program(model, cfg, settings=SimSettings(t_final=6.0), controller_gains="reduced"), x0)
        assert tr.outcome != "converged" and len(tr.t) == 6000
        n = len(model.coordinates)
        peak = lambda a: np.abs(tr.x[a * 1000:(a + 2) * 1000, :n] - sd2.x_eq[:n]).max()
        growth = peak(4) / peak(0)
        assert abs(growth / np.exp(4 * sigma) - 1) < 0.15, (growth, np.exp(4 * sigma))


def test_build_refuses_an_unstable_loop_unless_allowed(tmp_path, capsys):
    """apply_cap = true (the paper's reduced gains) is unstable: one line naming the spectral
    radius and the estimator, exit 2, nothing written; with allow_unstable the header and the
    summary say UNSTABLE and report.json has the radius."""
    from modelgen.cli import main
    text = builtin("minitaur").text.replace("apply_cap = false", "apply_cap = true")
    bad = tmp_path / "capped.toml"
    bad.write_text(text)
    out = tmp_path / "out"
    assert main(["build", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unstable" in err[0] and "spectral radius" in err[0] and "differences" in err[0]
    assert not out.exists()
    ok = tmp_path / "allowed.toml"
    ok.write_text(text.replace("apply_cap = true", "apply_cap = true\nallow_unstable = true"))
    assert main(["build", str(ok), "--out", str(out)]) == 0
    summary = capsys.readouterr().out
    assert "UNSTABLE" in summary
    header = (out / "minitaur.h").read_text()
    assert "UNSTABLE" in header.split("*/")[0]
    import json
    rep = json.loads((out / "report.json").read_text())["loop"]
    assert rep["stable"] is False and rep["spectral_radius"] > 1 and rep["estimator"] == "differences"


def test_broken_step_makes_simulate_fall():
    """The simulator runs the header's controller step: flip the sign of the rate filter's
    update inside the step (a defect no other function shares) and the run falls; the intact
    header converges from the same start."""
    model, cfg = models.get("minitaur"), builtin("minitaur")
    prog = program(model, cfg, settings=SimSettings(t_final=2.0))
    x0 = initial_state(model, cfg)
    assert simulate(prog, x0).outcome == "converged"
    src = dict(prog.sources)
    h = src["minitaur.h"]
    target = "est->v[i] += "
    assert h.count(target) == 1
    src["minitaur.h"] = h.replace(target, "est->v[i] -= ")
    broken = dataclasses.replace(prog, sources=tuple(src.items()))
    assert simulate(broken, x0).outcome == "fell"


def test_gyro_kind_from_equilibrium_with_perfect_sensors_stays():
    """The issue's report: the gyro kind's step fell within 70-92 ticks from the equilibrium with
    perfect sensors. Now: 3 s from exactly upright through the C step, converged (a slow lean of
    9e-4 rad remains at 3 s; not investigated)."""
    model = models.get("minitaur")
    cfg = load(model, gyro_config_text(builtin("minitaur").text), "gyro")
    from modelgen.symbolic.linearization import equilibrium_values
    x_eq, _ = equilibrium_values(model, cfg.parameters)
    from modelgen.sim import Sensors, gyro_sensors
    sen = gyro_sensors(Sensors(), 1.0, 0.0, 0.0)
    tr = simulate(program(model, cfg, settings=SimSettings(t_final=3.0, sensors=sen)), x_eq)
    # what is left after 3 s: 9e-4 rad of a slow lean (measured; bound 2e-3), not a fall
    assert tr.outcome == "converged" and np.max(np.abs(tr.x[-1] - x_eq)) < 2e-3


@pytest.mark.slow
def test_schedule_setpoint_ramps_and_a_step_would_fall():
    """set_delta(0.14) from 0.20 at the release: at the schedule's default max_rate the robot walks
    down and stands at 0.14; the same request as a step (max_rate 1e3 m/s) falls (the issue
    measured 114 ms)."""
    model = models.get("minitaur")
    base = builtin("minitaur").text.replace(
        "[simulation]", "[schedule]\nparameter = \"delta\"\nvalues = [0.14, 0.17, 0.20, 0.23, 0.26]\n\n[simulation]", 1)
    outcomes = {}
    for label, text in (("ramp", base), ("step", base.replace('values = [0.14', 'max_rate = 1000.0\nvalues = [0.14'))):
        cfg = load(model, text, label)
        prog = program(model, cfg, settings=SimSettings(t_final=4.0, setpoint=0.14))
        from modelgen.symbolic.linearization import equilibrium_values
        x_eq, _ = equilibrium_values(model, cfg.parameters)
        tr = simulate(prog, x_eq)
        outcomes[label] = (tr.outcome, tr.x[-1, 0])
    assert outcomes["step"][0] == "fell", outcomes
    assert outcomes["ramp"][0] != "fell" and abs(outcomes["ramp"][1] - 0.14) < 2e-3, outcomes


def test_bad_loop_option_refused():
    model = models.get("minitaur")
    with pytest.raises(InputError, match="allow_unstable"):
        load(model, builtin("minitaur").text.replace("apply_cap = false", "allow_unstable = 1"), "x")


def test_kalman_after_a_sensor_freeze_the_driver_resets():
    """All readings frozen for 150 ms while standing (minitaur_robust, its gyro's bias): the
    Kalman step keeps correcting with stale readings, and when they move again its estimate is
    off and the robot falls; a driver that calls estimator_reset() when they move again stands
    (measured with the filter's transient after a seed: no reset survives <= 100 ms, falls at
    150 ms; with the reset, which restarts the transient, it survives 150 ms; 200 ms falls either
    way; with the steady-state gain only, no reset fell from 100 ms). The differences design
    survives 200 ms."""
    from modelgen import ROOT
    from modelgen.sim import Sensors, estimator_sensors
    model, cfg = load_for(str(ROOT / "examples/minitaur_robust.toml"), None)
    sen = estimator_sensors(Sensors(), cfg.estimator)
    x0 = initial_state(model, cfg, {"gamma": 0.0, "phi": 0.0})
    out = {}
    for reset in (False, True):
        st = SimSettings(t_final=4.0, sensors=sen, freeze=(0.5, 0.15), reset_after_freeze=reset)
        out[reset] = simulate(program(model, cfg, settings=st), x0).outcome
    assert out == {False: "fell", True: "converged"}, out
    tr = simulate(program(model, cfg, settings=SimSettings(t_final=4.0, sensors=sen)), x0)
    assert tr.outcome == "converged"  # the freeze is what fells it
