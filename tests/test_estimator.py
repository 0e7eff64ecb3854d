"""The steady-state Kalman filter (design.estimator) and its simulation (LQG, issue 12)."""
import dataclasses

import numpy as np
import pytest

from modelgen.config import builtin
from modelgen.design.estimator import _check_detectable, kalman, stance_measurement_matrix
from modelgen.design.gains import linear_design
from modelgen.errors import InputError
from modelgen.sim import Sensors, SimSettings, gyro_sensors, paper_sensors, program, simulate
from modelgen.studies.basin import x0_grid
from modelgen.symbolic import models


@pytest.fixture(scope="module")
def minitaur():
    model, cfg = models.get("minitaur"), builtin("minitaur")
    d, _, _ = linear_design(model, cfg)
    return model, cfg, d


def _riccati_by_iteration(Ad, C, W, V, steps=20000):
    """Independent reference: the filter's a-priori covariance recursion run to its fixed point."""
    P = np.eye(Ad.shape[0])
    for _ in range(steps):
        S = C @ P @ C.T + V
        P_new = Ad @ (P - P @ C.T @ np.linalg.solve(S, C @ P)) @ Ad.T + W
        if np.max(np.abs(P_new - P)) <= 1e-15 * max(1.0, np.abs(P).max()):
            break
        P = P_new
    return P_new


@pytest.mark.parametrize("gyro", [None, np.radians(0.005)])
def test_kalman_gain_is_the_riccati_fixed_point(minitaur, gyro):
    model, cfg, d = minitaur
    kf = kalman(model, cfg, d, paper_sensors(9), gyro, (3.0, 3.0, 3.0))
    P = _riccati_by_iteration(kf.Ad, kf.C, kf.W, kf.V)
    scale = np.abs(P).max()
    assert np.abs(kf.P_prior - P).max() <= 1e-6 * scale
    L = P @ kf.C.T @ np.linalg.inv(kf.C @ P @ kf.C.T + kf.V)
    assert np.abs(kf.L - L).max() <= 1e-6 * np.abs(L).max()
    # separation: the estimator error (I - L C) Ad is stable, and so is the LQR loop
    assert np.abs(kf.eig_estimator).max() < 1 and np.abs(kf.eig_controller).max() < 1
    n = len(model.states)
    assert kf.Ad.shape == ((n + 1, n + 1) if gyro else (n, n))


def test_measurements_are_what_the_sensors_give_independently(minitaur):
    model, cfg, d = minitaur
    C = stance_measurement_matrix(model)
    x = np.array([0.01, 0.02, 0.03, 0.04, 0.05, 0.06])
    assert np.allclose(C @ x, [0.01, 0.02 - 0.03, 0.03, 0.06])


def test_undetectable_measurements_refused(minitaur):
    model, cfg, d = minitaur
    with pytest.raises(InputError, match="do not observe the mode"):
        _check_detectable(np.asarray(d.Ad), np.zeros((3, 6)), cfg)


def test_lqg_with_exact_sensors_recovers_the_ideal_loop(minitaur):
    """Noise-free sensors (and gyro): the filter's estimate converges to the state and the
    loop converges from where the ideal-sensor loop does."""
    model, cfg, _ = minitaur
    x0 = x0_grid(model, cfg, [2.0], [-2.0])[0]
    sen = dataclasses.replace(gyro_sensors(Sensors(), 0.0, 0.0, 0.0), kalman_process_noise=(1.0, 1.0, 1.0))
    tr = simulate(program(model, cfg, settings=SimSettings(t_final=3.0, sensors=sen)), x0, 1)
    assert tr.outcome == "converged"
    # what is left: the initial draw's slow bias mode and the linear model's mismatch (measured
    # at most 5.3e-4 over seeds 0-3; bound 2x)
    assert np.abs(tr.x_est[-1] - tr.x[-1]).max() < 1e-3


def test_lqg_estimate_error_matches_its_predicted_covariance(minitaur):
    """IMU pitch noise and a biased, noisy gyro, no encoder quantisation (not white at rest), no
    disturbance on the plant: the estimate's error e+ = x - x+ obeys e+_k = (I - L_k C) Ad e+_k-1 - L_k v,
    L_k the header's gain of correction k after the seed (the transient's, then the steady state's),
    started where the step seeds it at the release (measured positions, so gamma and phi carry the
    same IMU error; zero rates at rest; the bias's offset is deterministic and leaves the spread
    alone). Its covariance after 1000 ticks by that
    recursion (an independent prediction) against 200 seeds of the simulation: std within 4 sigma
    of the ensemble's sampling error (20 %)."""
    model, cfg, d = minitaur
    # 0.005 rad: white 0.0723 rad at 1 kHz moves the IMU pitch by 0.1 rad per tick, beyond phi's
    # rate gate (34.9 rad/s: the step holds, then stops), and the step seeds its pitch from one
    # reading (README: what the driver does at the release)
    base = dataclasses.replace(Sensors(), imu_noise_rms=0.005)
    sen = dataclasses.replace(gyro_sensors(base, 0.0), kalman_process_noise=(3.0, 3.0, 3.0))
    prog = program(model, cfg, settings=SimSettings(t_final=1.05, sensors=sen))
    # the filter the header runs (designed for the paper's sensors, here run on these)
    from modelgen.design.estimator import header_filter
    from modelgen.sim import controller_config
    kf = header_filter(model, controller_config(cfg, sen), d.Ad, d.Bd, d.K_discrete)
    from modelgen.codegen.reference import transient_gain

    V = np.diag([0.0, 0.0, sen.imu_noise_rms ** 2, sen.gyro_noise_density ** 2 / cfg.dt])
    v0 = np.zeros(len(kf.Ad))
    v0[1] = v0[2] = 1.0
    S = sen.imu_noise_rms ** 2 * np.outer(v0, v0)
    for k in range(1, 1001):   # the gain of each correction: the transient's after the seed
        L = transient_gain(kf, k)
        F = (np.eye(len(kf.Ad)) - L @ kf.C) @ kf.Ad
        S = F @ S @ F.T + L @ V @ L.T
    x0 = x0_grid(model, cfg, [0.0], [0.0])[0]
    errs = np.array([(lambda tr: tr.x_est[1000] - tr.x[1000])(simulate(prog, x0, seed)) for seed in range(200)])
    want = np.sqrt(np.diag(S))[:6]
    for i in (1, 2, 4, 5):  # gamma, phi and their rates (l's error, ~1e-6, is float rounding)
        assert abs(errs[:, i].std() / want[i] - 1) < 4 / np.sqrt(2 * len(errs)), (i, errs[:, i].std(), want[i])


@pytest.mark.parametrize("kind", ["differences", "gyro"])
@pytest.mark.slow
def test_rate_noise_formula_against_the_header_estimator(minitaur, kind):
    """design.estimator.rate_noise against the header's estimator (its Python reference, which
    the fault-contract tests hold to the C) fed 20000 ticks at rest: motor angles with the
    simulator's encoder noise (9 useful bits: +-4 counts uniform, quantised), the IMU pitch with
    0.0723 rad white noise, the gyro with the MPU-6000 density. The rate estimates' std within 5 %
    (sampling error of the correlated sequence: about 1.5 % for the slowest, tau = 5 ms)."""
    from modelgen.codegen.reference import ControllerStep, StepDesign
    from modelgen.config import load
    from modelgen.design.controller import design_controller
    from modelgen.design.estimator import rate_noise
    from modelgen.sim import GYRO_NOISE_DENSITY
    from modelgen.symbolic.kinematics import FiveBarLeg
    model, cfg, _ = minitaur
    if kind == "gyro":  # the IMU pitch only through a slow complementary filter
        cfg = load(model, cfg.text + '\n[estimator]\nkind = "gyro"\npitch_filter_tau = 1.0\n', "gyro.toml")
    from modelgen.build import build_outputs
    _, report = build_outputs(model, cfg)
    d = StepDesign.from_design(design_controller(model, cfg))
    d = dataclasses.replace(d, max_step=None)  # white IMU noise at 1 kHz would trip the gate
    sen = paper_sensors(9)
    x_eq = d.x_eq
    th = np.ravel(FiveBarLeg(0.1, 0.2).inverse_numeric(*x_eq[:3]))
    lsb = 2 * np.pi / 4096
    rng = np.random.default_rng(1)
    ref, rates = ControllerStep(d), []
    for k in range(20000):
        counts = np.round(th / lsb) + rng.integers(-4, 5, 2)
        m = [*(counts * lsb), x_eq[2] + sen.imu_noise_rms * rng.normal()]
        if kind == "gyro":
            m.append(GYRO_NOISE_DENSITY / np.sqrt(cfg.dt) * rng.normal())
        ref.step(m)
        if k >= 500:
            rates.append(ref.last_x[4:6])
    got = np.std(rates, axis=0)
    want = rate_noise(model, cfg, sen, cfg.velocity_filter_tau, GYRO_NOISE_DENSITY if kind == "gyro" else None)
    assert got[0] == pytest.approx(want["gamma_dot"], rel=0.05) and got[1] == pytest.approx(want["phi_dot"], rel=0.05), \
        (got, want)


@pytest.mark.slow
def test_the_gate_lets_the_paper_imu_noise_through_the_flashed_step():
    """Under the paper's conditions (white IMU error 0.0723 rad, 9-bit encoders, +5 % mass, 1.2
    mm l(0) error) a gyro design (the shipped robust weights, complementary-filtered pitch) held
    at upright and released: with the gate's noise allowance (the default, 5 standard
    deviations) no run falls (measured: 8 of 8 converge); without it (gate_sigmas = 0) the
    pitch's 0.1 rad per tick trips the 0.035 rad gate and the step stops (measured: 7 of 8 fall)."""
    from modelgen.config import load_for
    from modelgen.sim import OUTCOMES, run_many
    from modelgen.studies.search import Conditions, design_from
    from modelgen.symbolic.linearization import equilibrium_values

    model, cond = models.get("minitaur"), Conditions()
    robust = load_for("examples/minitaur_robust.toml", None)[1]
    gyro = design_from(robust, {"angles": 1.0, "angle_rates": 1.0, "leg": 1.0, "hip_torque": 1.0}, "gyro", "gyro")
    x, _ = equilibrium_values(model, gyro.parameters)
    x = np.array(x, float)
    x[0] += cond.l0_error
    fell = {}
    for sig in (gyro.safety.gate_sigmas, 0.0):
        cfg = dataclasses.replace(gyro, safety=dataclasses.replace(gyro.safety, gate_sigmas=sig))
        prog = program(model, cfg, {"m": cfg.parameters["m"] * (1 + cond.mass_error)},
                       dataclasses.replace(SimSettings(), sensors=cond.sensors(cfg)))
        out, _ = run_many(prog, np.array([x] * 8), np.arange(8))
        fell[sig] = int(np.sum(out == OUTCOMES.index("fell")))
    assert gyro.safety.gate_sigmas == 5.0
    assert fell[5.0] == 0 and fell[0.0] >= 6, fell


@pytest.fixture(scope="module")
def robust_filter():
    from modelgen.config import load_for
    from modelgen.design.controller import design_controller

    model = models.get("minitaur")
    cfg = load_for("examples/minitaur_robust.toml", None)[1]
    return model, cfg, design_controller(model, cfg).kalman


def test_the_transient_starts_from_the_seed_and_settles_on_the_steady_gain(robust_filter):
    """After a seed the header's gain is the time-varying Kalman gain from the seed's error
    covariance (the stationary posterior plus the IMU's variance on the seeded pitch and gamma):
    its first knot is P1 C' (C P1 C' + V)^-1 with P1 = Ad P_seed Ad' + W, recomputed here with
    numpy's inverse; its last is within 1 % of the steady-state L in every column; in between it
    matches numpy's recursion (1e-6: the table is rounded to the gains' digits)."""
    model, cfg, kf = robust_filter
    s2 = cfg.estimator.imu_noise_rms ** 2
    extra = kf.P_seed - kf.P_post
    np.testing.assert_allclose(extra[1:3, 1:3], np.full((2, 2), s2), rtol=1e-12)
    assert np.count_nonzero(np.abs(extra) > 1e-15) == 4
    Ad, C, V, W = kf.Ad, kf.C, kf.V, kf.W
    P = Ad @ kf.P_seed @ Ad.T + W
    ref = {}
    for k in range(1, kf.L_ticks[-1] + 1):
        L = P @ C.T @ np.linalg.inv(C @ P @ C.T + V)
        ref[k] = L
        IKC = np.eye(len(P)) - L @ C
        P = Ad @ (IKC @ P @ IKC.T + L @ V @ L.T) @ Ad.T + W
    assert kf.L_ticks[0] == 1 and np.all(np.diff(kf.L_ticks) > 0)
    for k, g in zip(kf.L_ticks, kf.L_table):
        np.testing.assert_allclose(g, ref[int(k)], rtol=0, atol=1e-6 * np.abs(ref[int(k)]).max())
    col = np.linalg.norm(kf.L_table[-1] - kf.L, axis=0) / np.linalg.norm(kf.L, axis=0)
    assert np.all(col <= 1e-2)
    # the transient matters: the first correction weighs the IMU about 1700x the steady state
    assert kf.L_table[0][2, 2] > 100 * kf.L[2, 2]


def test_the_steps_transient_gain_is_linear_between_the_knots(robust_filter):
    """codegen.reference.transient_gain (as the header computes it): the table at its knots,
    linear between, the steady-state L before the first correction and from the last knot on."""
    from modelgen.codegen.reference import transient_gain

    _, _, kf = robust_filter
    t = kf.L_ticks
    j = int(np.flatnonzero(np.diff(t) > 2)[0])
    mid = (t[j] + t[j + 1]) // 2
    w = (mid - t[j]) / (t[j + 1] - t[j])
    np.testing.assert_array_equal(transient_gain(kf, int(t[j])), kf.L_table[j])
    np.testing.assert_allclose(transient_gain(kf, int(mid)), (1 - w) * kf.L_table[j] + w * kf.L_table[j + 1],
                               rtol=0, atol=1e-15)
    for k in (0, int(t[-1]), int(t[-1]) + 100):
        np.testing.assert_array_equal(transient_gain(kf, k), kf.L)


@pytest.mark.slow
def test_the_kalman_design_stands_under_the_paper_conditions_from_upright():
    """The shipped LQG (examples/minitaur_robust.toml) under the paper's conditions through the
    flashed step, released at upright (l(0) 1.2 mm off), 8 noise seeds: no run falls (measured:
    6 converge, 2 stand without settling; with the steady-state gain from the seed 5 of 8 fell,
    the pitch seeded from one IMU reading, 0.07 rad RMS off, and corrected at 3e-4 a tick)."""
    from modelgen.config import load_for
    from modelgen.sim import OUTCOMES, run_many
    from modelgen.studies.search import Conditions
    from modelgen.symbolic.linearization import equilibrium_values

    model, cond = models.get("minitaur"), Conditions()
    cfg = load_for("examples/minitaur_robust.toml", None)[1]
    prog = program(model, cfg, {"m": cfg.parameters["m"] * (1 + cond.mass_error)},
                   dataclasses.replace(SimSettings(), sensors=cond.sensors(cfg)))
    x, _ = equilibrium_values(model, cfg.parameters)
    x = np.array(x, float)
    x[0] += cond.l0_error
    out, _ = run_many(prog, np.array([x] * 8), np.arange(8))
    assert not np.any(out == OUTCOMES.index("fell")), [OUTCOMES[o] for o in out]
