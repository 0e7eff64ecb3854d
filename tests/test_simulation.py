"""Closed-loop simulation with the generated firmware controller in the loop."""
import dataclasses

import numpy as np
import pytest
import scipy.integrate as si
import sympy as sp

from modelgen.build import build_outputs
from modelgen.config import builtin
from modelgen.design.controller import design_controller
from modelgen.sim import Sensors, SimSettings, initial_state, program, run_many, simulate
from modelgen.studies.basin import x0_grid
from modelgen.symbolic import models
from modelgen.symbolic.numerics import casadi_model


@pytest.fixture(scope="module")
def minitaur():
    return models.get("minitaur"), builtin("minitaur")


@pytest.fixture(scope="module")
def acrobot():
    model = models.get("acrobot")
    return model, builtin("acrobot")


def near_upright(model, cfg, gamma_deg, dphi_deg, l_err=0.0):
    return x0_grid(model, cfg, [gamma_deg], [dphi_deg], l_err)[0]


def test_nominal_design_converges_from_small_error(minitaur):
    model, cfg = minitaur
    tr = simulate(program(model, cfg), near_upright(model, cfg, 3.0, -3.0))
    assert tr.outcome == "converged"
    assert np.abs(tr.x[-1] - [0.2, 0, np.pi / 2, 0, 0, 0]).max() < 1e-3
    assert tr.metrics["liftoff_time"] < 0 and tr.metrics["min_normal_force"] > 0


def test_fallen_run_is_classified_not_raised(minitaur):
    model, cfg = minitaur
    tr = simulate(program(model, cfg), near_upright(model, cfg, 40.0, 30.0))
    assert tr.outcome == "fell" and tr.metrics["t_end"] < 2.0


def test_energy_conserved_with_zero_input_and_no_damping(acrobot):
    model, cfg = acrobot
    cfg = dataclasses.replace(cfg, parameters={**cfg.parameters, "b1": 0.0, "b2": 0.0})
    st = SimSettings(t_final=2.0, open_loop=True, fall_q=(1e3, 1e3))
    tr = simulate(program(model, cfg, settings=st), [np.pi - 0.6, 0.4, 0.0, 0.0])
    values = {model.symbol(k): v for k, v in cfg.parameters.items()}
    E = sp.lambdify(model.states, (model.kinetic + model.potential).subs(values), "numpy")
    energy = E(*tr.x.T)
    swing = np.ptp(tr.x[:, 0])
    assert swing > 0.5  # it really moved
    assert np.abs(energy - energy[0]).max() < 1e-8 * (abs(energy[0]) + 10)


@pytest.mark.parametrize("path", ["step", "idealised"])
def test_trajectory_matches_scipy_reference(acrobot, path):
    """Same ZOH loop computed independently: scipy solve_ivp on CasADi dynamics, the LQR law in
    numpy (double controller so the comparison is not limited by float). ``step``: the
    controller step's filtered differences of exact readings (zero rates while held at x0 over
    the warm-up, then v += a ((q - q_prev) / dt - v)); ``idealised``: the law on the true state."""
    model, cfg = acrobot
    cfg = cfg.with_scalar("double")
    sen = Sensors(idealised=True) if path == "idealised" else Sensors()
    st = SimSettings(t_final=0.5, sensors=sen)
    x0 = np.array([np.pi + 0.05, -0.05, 0.0, 0.0])
    tr = simulate(program(model, cfg, settings=st), x0)
    files, rep = build_outputs(model, cfg)
    K = np.array(rep["K_discrete"])
    x_eq, u_eq = np.array(rep["equilibrium"]["x_eq"]), np.array(rep["equilibrium"]["u_eq"])
    cm = casadi_model(model)
    p = [cfg.parameters[k] for k in cm.parameter_names]
    n = len(model.coordinates)
    a = cfg.dt / (cfg.velocity_filter_tau + cfg.dt)
    x = x0.copy()
    q_prev, v = x0[:n].copy(), np.zeros(n)
    for k in range(len(tr.t)):
        np.testing.assert_allclose(tr.x[k], x, rtol=0, atol=1e-7)
        if path == "idealised":
            xc = x
        else:
            v = v + a * ((x[:n] - q_prev) / cfg.dt - v)
            q_prev = x[:n].copy()
            xc = np.r_[x[:n], v]
        u = np.clip(u_eq - K @ (xc - x_eq), cfg.u_min, cfg.u_max)
        sol = si.solve_ivp(lambda t, y: np.array(cm.forward_dynamics(y, u, p)).ravel(), (0, cfg.dt), x,
                           rtol=1e-12, atol=1e-13)
        x = sol.y[:, -1]
    assert path == "idealised" or np.max(np.abs(tr.x_est[5:, n:] - tr.x[5:, n:])) > 1e-4  # the rates are estimated


def test_mass_error_leaves_the_static_leg_offset(minitaur):
    """Feedforward F = m_hat g with a heavier plant: at rest F = m g, so the leg settles
    (m - m_hat) g / K_ll short of delta."""
    model, cfg = minitaur
    m_true = cfg.parameters["m"] * 1.05
    tr = simulate(program(model, cfg, {"m": m_true}), near_upright(model, cfg, 0.0, 0.0))
    K = np.array(build_outputs(model, cfg)[1]["K_discrete"])
    expected = -(m_true - cfg.parameters["m"]) * cfg.parameters["g"] / K[0, 0]
    assert tr.x[-1, 0] - 0.2 == pytest.approx(expected, rel=1e-3)


def test_ground_reaction_force_and_liftoff(minitaur):
    model, cfg = minitaur
    tr = simulate(program(model, cfg), near_upright(model, cfg, 5.0, -2.0))
    values = {model.symbol(k): v for k, v in cfg.parameters.items()}
    cm = casadi_model(model)
    p = [cfg.parameters[k] for k in cm.parameter_names]
    from modelgen.symbolic.model import time_derivative
    acc = [time_derivative(c, model.coordinates, 2).subs(values) for c in model.com]
    f = sp.lambdify(list(model.states) + list(model.accelerations), acc, "numpy")
    m, g = cfg.parameters["m"], cfg.parameters["g"]
    for k in range(0, len(tr.t), 97):
        qdd = np.array(cm.forward_dynamics(tr.x[k], tr.u[k], p)).ravel()[3:]
        ax, ay = f(*tr.x[k], *qdd)
        np.testing.assert_allclose(tr.grf[k], [m * ax, m * (ay + g)], rtol=1e-9, atol=1e-9)
    # no leg force, no hip torque: nothing pushes on the ground, liftoff at once
    st = SimSettings(open_loop=True, strict_contact=True)
    tr = simulate(program(model, cfg, settings=st), near_upright(model, cfg, 0.0, 0.0))
    assert tr.metrics["liftoff_time"] == 0.0 and tr.outcome in ("lifted_off", "fell")


def test_imu_noise_and_bias_statistics(minitaur):
    model, cfg = minitaur
    cfg = cfg.with_scalar("double")
    sen = Sensors(imu_noise_rms=0.02, imu_bias=0.01)
    tr = simulate(program(model, cfg, settings=SimSettings(t_final=1.0, sensors=sen)),
                  near_upright(model, cfg, 1.0, -1.0), seed=5)
    err = tr.x_est[:, 2] - tr.x[:, 2]
    assert err.mean() == pytest.approx(0.01, abs=3 * 0.02 / np.sqrt(len(err)))
    assert err.std() == pytest.approx(0.02, rel=0.06)


def test_encoder_quantization_step_and_noise(acrobot):
    model, cfg = acrobot
    cfg = cfg.with_scalar("double")
    x0 = np.array([np.pi + 0.05, -0.05, 0.0, 0.0])
    lsb = 2 * np.pi / 2**12
    # all 12 bits useful: pure quantization, readings are whole counts within half a count
    tr = simulate(program(model, cfg, settings=SimSettings(
        t_final=0.5, sensors=Sensors(encoder_bits=12, encoder_useful_bits=12))), x0)
    counts = tr.x_est[:, :2] / lsb
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)
    assert np.abs(tr.x_est[:, :2] - tr.x[:, :2]).max() <= lsb / 2 + 1e-12
    # 9 useful bits: 3 noisy counts, i.e. a uniform integer spread of +-4 counts
    tr = simulate(program(model, cfg, settings=SimSettings(
        t_final=1.0, sensors=Sensors(encoder_bits=12, encoder_useful_bits=9))), x0, seed=3)
    noise = np.round(tr.x_est[:, :2] / lsb) - np.round(tr.x[:, :2] / lsb)
    assert noise.min() == -4 and noise.max() == 4
    assert noise.std() == pytest.approx(np.sqrt((9**2 - 1) / 12), rel=0.06)


def test_same_seed_same_result_and_seeds_matter(minitaur):
    model, cfg = minitaur
    st = SimSettings(t_final=0.5, sensors=Sensors(imu_noise_rms=0.01, velocity_filter_tau=0.005))
    prog = program(model, cfg, settings=st)
    x0 = near_upright(model, cfg, 3.0, -3.0)
    a, b, c = simulate(prog, x0, 1), simulate(prog, x0, 1), simulate(prog, x0, 2)
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.array_equal(a.x, c.x)


def test_parallel_executor_bit_for_bit(minitaur):
    from concurrent.futures import ProcessPoolExecutor
    model, cfg = minitaur
    prog = program(model, cfg, settings=SimSettings(t_final=0.5, sensors=Sensors(imu_noise_rms=0.005)))
    X = x0_grid(model, cfg, np.linspace(-8, 8, 40), np.linspace(8, -8, 40))
    seeds = np.arange(40, dtype=np.uint64)
    o1, m1 = run_many(prog, X, seeds, None, chunk=7)
    with ProcessPoolExecutor(2) as ex:
        o2, m2 = run_many(prog, X, seeds, ex, chunk=7)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(m1, m2)


@pytest.mark.slow
def test_dask_local_cluster_bit_for_bit(minitaur):
    distributed = pytest.importorskip("distributed")
    model, cfg = minitaur
    prog = program(model, cfg, settings=SimSettings(t_final=0.5, sensors=Sensors(imu_noise_rms=0.005)))
    X = x0_grid(model, cfg, np.linspace(-8, 8, 24), np.linspace(8, -8, 24))
    seeds = np.arange(24, dtype=np.uint64)
    o1, m1 = run_many(prog, X, seeds, None, chunk=5)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None,
                                  processes=True) as cluster, distributed.Client(cluster) as client:
        o2, m2 = run_many(prog, X, seeds, client.get_executor(), chunk=5)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(m1, m2)


def test_convergence_certificate_is_what_it_says():
    """P solves the sampled loop's Lyapunov equation; on the level set c/0.25 the linear law
    stays inside the input and motor limits (checked at 2000 boundary points)."""
    from modelgen.design import lqr
    from modelgen.sim import CONVERGED_LEVEL, certificate
    from modelgen.symbolic.kinematics import FiveBarLeg
    from modelgen.symbolic.linearization import linearize
    model, cfg = models.get("minitaur"), builtin("minitaur")
    design = design_controller(model, cfg)
    cert = certificate(model, design, cfg.parameters)
    K = design.gains
    A, B, x_eq, u_eq = linearize(model).numeric(cfg.parameters)
    Ad, Bd = lqr.c2d(A, B, cfg.dt)
    Acl = Ad - Bd @ K
    assert np.allclose(cert.x_ss, x_eq, atol=1e-9)  # nominal plant: the equilibrium is upright
    res = Acl.T @ cert.P @ Acl - cert.P + cfg.Q + K.T @ cfg.R @ K
    assert np.max(np.abs(res)) < 1e-6 * np.max(np.abs(cert.P))
    c = cert.level / CONVERGED_LEVEL
    rng = np.random.default_rng(0)
    L = np.linalg.cholesky(np.linalg.inv(cert.P))
    leg = FiveBarLeg(0.1, 0.2)
    worst = 0.0
    for _ in range(2000):
        z = rng.normal(size=6)
        dx = L @ (z / np.linalg.norm(z)) * np.sqrt(c)  # dx' P dx = c
        assert dx @ cert.P @ dx == pytest.approx(c, rel=1e-9)
        u = u_eq - K @ dx
        mt = np.ravel(leg.motor_torques_numeric(u[0], u[1], x_eq[0], legs=2))
        worst = max(worst, np.max(np.abs(mt)) / cfg.motor_torque_limit, np.max(u / cfg.u_max))
        assert np.all(u >= cfg.u_min - 1e-9) and np.all(u <= cfg.u_max + 1e-9)
        assert np.all(np.abs(mt) <= cfg.motor_torque_limit + 1e-9)
    assert worst > 0.95  # the level is the largest such: some boundary point is at a limit


def test_unstable_loop_never_converges_and_stable_one_does():
    """From (1, -1) deg the capped loop (linearly unstable) looks settled after 2 s under the old
    tolerance test; now it is never 'converged', even over 10 s. The nominal loop converges
    inside the certified set, and a 5 % mass error converges to its own offset equilibrium."""
    from modelgen.sim import certificate
    from modelgen.studies.basin import x0_grid
    model, cfg = models.get("minitaur"), builtin("minitaur")
    x0 = x0_grid(model, cfg, [1.0], [-1.0])[0]
    for t_final in (2.0, 10.0):
        tr = simulate(program(model, cfg, settings=SimSettings(t_final=t_final), controller_gains="reduced"), x0)
        assert tr.outcome in ("holds", "not_converged", "fell"), tr.outcome
    tr = simulate(program(model, cfg), x0)
    assert tr.outcome == "converged" and 0 < tr.metrics["decided_time"] < 2.0
    prog = program(model, cfg, {"m": 5.25})
    tr = simulate(prog, x0)
    assert tr.outcome == "converged"
    design = design_controller(model, cfg)
    cert = certificate(model, design, dict(cfg.parameters, m=5.25))
    K_l = design.gains[0][0]
    # a heavier body compresses the leg until K_l (delta - l) makes up the missing 0.25 kg x g
    assert cert.x_ss[0] - 0.2 == pytest.approx(-0.25 * 9.81 / K_l, rel=0.05)
    assert tr.x[-1][0] == pytest.approx(cert.x_ss[0], abs=2e-4)


@pytest.mark.parametrize("tau", [0.0, 0.1])
def test_imu_error_models(tau):
    """The IMU pitch error the firmware sees (phi estimate - true phi) has the stated RMS, and is
    white (tau = 0) or Gauss-Markov with lag-1 autocorrelation exp(-dt / tau)."""
    model, cfg = models.get("minitaur"), builtin("minitaur")
    sen = Sensors(imu_noise_rms=1e-3, imu_tau=tau)
    prog = program(model, cfg, settings=SimSettings(t_final=20.0, sensors=sen))
    tr = simulate(prog, np.array([0.2, 0.0, np.pi / 2, 0, 0, 0]), seed=3)
    assert len(tr.t) == 20000
    err = tr.x_est[:, 2] - tr.x[:, 2]
    rms = np.sqrt(np.mean(err**2))
    rho1 = np.corrcoef(err[:-1], err[1:])[0, 1]
    # 20 s at tau = 0.1 s: about 100 correlation times, RMS within about 7 % (1 sigma): allow 25 %
    assert rms == pytest.approx(1e-3, rel=0.25)
    if tau == 0:
        assert abs(rho1) < 4 / np.sqrt(len(err))
    else:
        assert rho1 == pytest.approx(np.exp(-cfg.dt / tau), abs=0.005)


@pytest.mark.parametrize("name", ["minitaur", "acrobot", "cart_pendulum_2"])
def test_batched_kernel_bit_for_bit_with_the_scalar_loop(name):
    """mg_simulate_batched (LANES runs at once, plant vectorised) against mg_simulate: the same
    outcomes, metrics and traces to the bit, with sensor noise (per-run random streams), runs of
    every length (early falls refill lane slots) and a run count that does not fill the last batch."""
    from modelgen.sim import LANES
    from modelgen.symbolic.linearization import equilibrium_values
    model, cfg = models.get(name), builtin(name)
    sensors = Sensors(imu_noise_rms=0.01, velocity_filter_tau=0.005) if name == "minitaur" else Sensors()
    prog = program(model, cfg, settings=SimSettings(t_final=0.6, sensors=sensors))
    x_eq, _ = equilibrium_values(model, cfg.parameters)
    n = 5 * LANES + 3
    rng = np.random.default_rng(7)
    X = np.tile(np.asarray(x_eq, float), (n, 1))
    nq = len(model.coordinates)
    X[:, :nq] += rng.uniform(-0.25, 0.25, (n, nq)) * np.where(np.arange(nq) == 0, 0.02 if name == "minitaur" else 1, 1)
    seeds = np.arange(n, dtype=np.uint64) + 11
    o1, m1, _ = prog.run(X, seeds, batched=False)
    o2, m2, _ = prog.run(X, seeds, batched=True)
    assert len(set(o1.tolist())) > 1 or name != "minitaur"  # a mix of fates, so slots refill
    np.testing.assert_array_equal(o1, o2)
    assert np.array_equal(m1.view(np.uint64), m2.view(np.uint64))
    _, _, t1 = prog.run(X[:3], seeds[:3], trace=True, batched=False)
    _, _, t2 = prog.run(X[:3], seeds[:3], trace=True, batched=True)
    assert np.array_equal(t1.view(np.uint64), t2.view(np.uint64))


def test_lane_forward_dynamics_equals_scalar_including_redone_lanes(tmp_path):
    """<prefix>_forward_dynamics_lanes against <prefix>_forward_dynamics on random states with
    angles in every quadrant, at the edges of the scalar quadrant +-1 shortcut, beyond the
    reduction's range (1e7 rad) and NaN: bit for bit; the
    loop over lanes is vectorised at -O2 (gcc's report)."""
    import subprocess

    from modelgen.codegen import c_header
    from modelgen.design.controller import plant_design
    from modelgen.symbolic.linearization import equilibrium_values
    model, cfg = models.get("minitaur"), builtin("minitaur")
    pc = dataclasses.replace(cfg, scalar="double", prefix="lp")
    x_eq, u_eq = equilibrium_values(model, cfg.parameters)
    header, _ = c_header(plant_design(model, pc, x_eq, u_eq), lanes=8)
    (tmp_path / "lp.h").write_text(header)
    (tmp_path / "t.c").write_text(r"""
#include <stdio.h>
#include <string.h>
#include <stdlib.h>
#include "lp.h"
int main(void) {
    double X[6][8], U[2][8], XD[6][8];
    int it, i, j, bad = 0;
    srand(3);
    for (it = 0; it < 20000; ++it) {
        for (j = 0; j < 8; ++j) {
            for (i = 0; i < 6; ++i) X[i][j] = (i == 0 ? 0.2 : 0.0) + (it % 2 ? 12.0 : 0.6) * ((double)rand() / RAND_MAX - 0.5);
            U[0][j] = 40.0 + rand() % 20; U[1][j] = 0.5 * (rand() % 5 - 2);
        }
        if (it == 5) X[1][3] = 1e7;
        if (it == 6) X[2][0] = NAN;
        if (it == 7) { X[1][1] = 0.7853981633974483; X[2][2] = -0.7853981633974483; X[1][4] = -0.0; }
        if (it == 8 || it == 9) {  /* the edges of the scalar function's quadrant +-1 shortcut */
            const double edge[8] = { 2.356194490192345, nextafter(2.356194490192345, 0.0),
                                     nextafter(2.356194490192345, 9.0), 0.7853981633974484,
                                     nextafter(0.7853981633974484, 9.0), 1.5707963267948966,
                                     3.5 * 0.7853981633974483, 1.5707963267341256 };
            for (j = 0; j < 8; ++j) X[1][j] = X[2][7 - j] = (it == 8 ? 1.0 : -1.0) * edge[j];
        }
        lp_forward_dynamics_lanes((const double (*)[8])X, (const double (*)[8])U, XD);
        for (j = 0; j < 8; ++j) {
            double x[6], u[2], xd[6];
            for (i = 0; i < 6; ++i) x[i] = X[i][j];
            u[0] = U[0][j]; u[1] = U[1][j];
            lp_forward_dynamics(x, u, xd);
            for (i = 0; i < 6; ++i) bad += memcmp(&xd[i], &XD[i][j], sizeof(double)) != 0;
        }
    }
    printf("%d\n", bad);
    return 0;
}
""")
    r = subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-fopt-info-vec-optimized", "-I",
                        str(tmp_path), str(tmp_path / "t.c"), "-o", str(tmp_path / "t"), "-lm"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    first = next(i for i, l in enumerate(header.splitlines(), 1) if "lp_forward_dynamics_lanes(" in l)
    vectorised = [int(l.split(":")[1]) for l in r.stderr.splitlines() if l.startswith(str(tmp_path / "lp.h"))
                  and "loop vectorized" in l]
    assert any(first < k < first + 8 for k in vectorised), r.stderr
    assert subprocess.run([str(tmp_path / "t")], capture_output=True, text=True, check=True).stdout.strip() == "0"


def _held_run(minitaur, sensors, seed=5, t_final=3.0):
    model, cfg = minitaur
    prog = program(model, cfg, settings=SimSettings(t_final=t_final, sensors=sensors))
    return simulate(prog, near_upright(model, cfg, 0.0, 0.0), seed)


def test_gyro_kind_with_exact_sensors_tracks_the_differences_kind(minitaur):
    """Exact readings: the gyro kind's pitch (gyro integrated by the trapezoid rule, IMU
    low-passed) and its rates (the same filtered differences) give the differences kind's
    estimate up to the trapezoid's error, so the two closed loops run alike (measured: states
    within 0.0087, estimates within 0.0078 from the config's start; bound 0.02)."""
    from modelgen.sim import gyro_sensors
    model, cfg = minitaur
    x0 = initial_state(model, cfg)
    runs = [simulate(program(model, cfg, settings=SimSettings(t_final=2.0, sensors=sen)), x0, 5)
            for sen in (Sensors(), gyro_sensors(Sensors(), pitch_filter_tau=1.0, noise_density=0.0, bias=0.0))]
    assert runs[0].outcome == runs[1].outcome == "converged"
    assert np.abs(runs[0].x - runs[1].x).max() < 0.02
    assert np.abs(runs[0].x_est - runs[1].x_est).max() < 0.02


def test_complementary_pitch_filter_spread_and_bias_offset(minitaur):
    """With IMU pitch noise sigma (white) and the complementary filter b = tau / (tau + dt):
    the pitch estimate's error is stationary with std sigma sqrt((1 - b) / (1 + b)), already
    at the release (the warm-up ran it while held), and a gyro bias leaves the offset tau * bias."""
    from modelgen.sim import gyro_sensors
    model, cfg = minitaur
    sigma, tau, bias = 0.005, 0.01, 0.05   # tick-to-tick IMU changes well inside phi's gate
    base = dataclasses.replace(Sensors(), imu_noise_rms=sigma)
    tr = _held_run(minitaur, gyro_sensors(base, pitch_filter_tau=tau, noise_density=0.0, bias=bias))
    err = tr.x_est[:, 2] - tr.x[:, 2]
    b = tau / (tau + cfg.dt)
    want = sigma * np.sqrt((1 - b) / (1 + b))
    n_eff = len(err) * (1 - b) / (1 + b)   # AR(1) with coefficient b: effective independent samples
    assert abs(err.mean() - tau * bias) < 4 * want / np.sqrt(n_eff)
    assert abs(err.std() / want - 1) < 4 / np.sqrt(2 * n_eff)
    # at the release (after the warm-up) the spread is already stationary: over an ensemble of seeds
    model, cfg = minitaur
    prog = program(model, cfg, settings=SimSettings(t_final=0.3, sensors=gyro_sensors(
        base, pitch_filter_tau=tau, noise_density=0.0, bias=bias)))
    x0 = near_upright(model, cfg, 0.0, 0.0)
    first = np.array([simulate(prog, x0, seed).x_est[0, 2] - x0[2] for seed in range(400)])
    assert abs(first.mean() - tau * bias) < 4 * want / np.sqrt(len(first))
    assert abs(first.std() / want - 1) < 4 / np.sqrt(2 * len(first))
