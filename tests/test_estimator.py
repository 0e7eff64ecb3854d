"""The steady-state Kalman filter (design.estimator) and its simulation (LQG, issue 12)."""
import dataclasses

import numpy as np
import pytest

from modelgen import models
from modelgen.build import design_for
from modelgen.config import builtin
from modelgen.design.estimator import _check_detectable, kalman, stance_measurement_matrix
from modelgen.errors import InputError
from modelgen.simulation import Sensors, SimSettings, gyro_sensors, paper_sensors, program, simulate
from modelgen.studies import x0_grid


@pytest.fixture(scope="module")
def minitaur():
    model, cfg = models.get("minitaur"), builtin("minitaur")
    d, _, _ = design_for(model, cfg)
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
    disturbance on the plant: the estimate's error e+ = x - x+ obeys e+_k+1 = (I - L C) Ad e+_k - L v,
    started from the filter's stationary draw N(0, P+). Its covariance after 1000 ticks by that
    recursion (an independent prediction) against 200 seeds of the simulation: std within 4 sigma
    of the ensemble's sampling error (20 %)."""
    model, cfg, d = minitaur
    base = dataclasses.replace(Sensors(), imu_noise_rms=0.0723)
    sen = dataclasses.replace(gyro_sensors(base, 0.0), kalman_process_noise=(3.0, 3.0, 3.0))
    prog = program(model, cfg, settings=SimSettings(t_final=1.05, sensors=sen))
    # the filter the header runs (designed for the paper's sensors, here run on these)
    from modelgen.design.estimator import header_filter
    from modelgen.simulation import controller_config
    kf = header_filter(model, controller_config(cfg, sen), d.Ad, d.Bd, d.K_discrete)
    F = (np.eye(len(kf.Ad)) - kf.L @ kf.C) @ kf.Ad
    V = np.diag([0.0, 0.0, sen.imu_noise_rms ** 2, sen.gyro_noise_density ** 2 / cfg.dt])
    S = kf.P_post.copy()
    for _ in range(1000):
        S = F @ S @ F.T + kf.L @ V @ kf.L.T
    x0 = x0_grid(model, cfg, [0.0], [0.0])[0]
    errs = np.array([(lambda tr: tr.x_est[1000] - tr.x[1000])(simulate(prog, x0, seed)) for seed in range(200)])
    want = np.sqrt(np.diag(S))[:6]
    for i in (1, 2, 4, 5):  # gamma, phi and their rates (l's error, ~1e-6, is float rounding)
        assert abs(errs[:, i].std() / want[i] - 1) < 4 / np.sqrt(2 * len(errs)), (i, errs[:, i].std(), want[i])
