"""Tests with power where a planted defect once survived (issue 21, section 3). Each compares
the code with a reference outside it: a formula, scipy, the TRM's cycle counts, the physics of a
constant bias, and each fails on the defect named in its docstring."""
import math
import shutil
import subprocess

import numpy as np
import pytest
import scipy.linalg as sla
import scipy.signal
from c_harness import CLib, compile_library

from modelgen import verify
from modelgen.codegen.reference import ControllerStep, StepDesign
from modelgen.config import builtin, load
from modelgen.design import lqr
from modelgen.design.controller import design_controller
from modelgen.design.estimator import kalman, process_noise
from modelgen.sim import GYRO_BIAS, SimSettings, certificate, controller_config, program, simulate
from modelgen.studies.basin import StudyOptions, x0_grid
from modelgen.symbolic import models, paper
from modelgen.symbolic.linearization import linearize

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")


@pytest.fixture(scope="module")
def minitaur():
    return models.get("minitaur"), builtin("minitaur")


# -- sim: "converged" ------------------------------------------------------------------------------

def test_converged_is_the_certificate_level_set_held_over_the_settle_window(minitaur):
    """Defect: "converged" judged with a level set 4x the certificate's. Reference: the trace's
    true states through the certificate's V = dx' P dx, recomputed here; the run is decided at
    the first step whose last settle_time / dt states are all inside V <= level (the check at
    step k judges the state after it, trace row k + 1). A 4x level decides ~0.2 s earlier."""
    model, cfg = minitaur
    cert = certificate(model, design_controller(model, cfg), cfg.parameters)
    settings = SimSettings(t_final=3.0)
    tr = simulate(program(model, cfg, settings=settings), x0_grid(model, cfg, [3.0], [-2.0])[0])
    assert tr.outcome == "converged"
    dx = tr.x - cert.x_ss
    inside = np.einsum("ki,ij,kj->k", dx, cert.P, dx) <= cert.level
    window = round(settings.settle_time / cfg.dt)
    first = next(j for j in range(window, len(inside)) if inside[j - window + 1:j + 1].all())
    assert tr.metrics["decided_time"] == pytest.approx(first * cfg.dt, abs=1e-9)
    # the 4x set would have been entered well before: the test resolves the difference
    loose = np.einsum("ki,ij,kj->k", dx, cert.P, dx) <= 4 * cert.level
    first4 = next(j for j in range(window, len(loose)) if loose[j - window + 1:j + 1].all())
    assert (first - first4) * cfg.dt > 0.05


# -- sim: strict contact ---------------------------------------------------------------------------

def test_slip_is_judged_against_mu(minitaur):
    """Defect: the strict-contact slip check ignoring mu. Reference: the trace's ground reaction
    force; with mu just below the run's largest |GRF_x| / GRF_y the outcome is "slipped" at the
    first step where |GRF_x| > mu GRF_y, with mu just above it the run converges."""
    model, cfg = minitaur
    x0 = x0_grid(model, cfg, [4.0], [-3.0])[0]
    free = simulate(program(model, cfg, settings=SimSettings(mu=10.0, strict_contact=True)), x0)
    assert free.outcome == "converged"
    ratio = np.abs(free.grf[:, 0]) / free.grf[:, 1]
    assert np.all(free.grf[:, 1] > 0) and 0.01 < ratio.max() < 1.0
    mu = 0.98 * ratio.max()
    tight = simulate(program(model, cfg, settings=SimSettings(mu=mu, strict_contact=True)), x0)
    assert tight.outcome == "slipped"
    assert tight.metrics["slip_time"] == pytest.approx(np.argmax(ratio > mu) * cfg.dt, abs=1e-9)
    loose = simulate(program(model, cfg, settings=SimSettings(mu=1.02 * ratio.max(), strict_contact=True)), x0)
    assert loose.outcome == "converged" and loose.metrics["slip_time"] < 0


# -- studies: the initial grid ---------------------------------------------------------------------

def test_the_initial_grid_adds_the_leg_length_error(minitaur):
    """Defect: the sign of the l(0) error flipped. Reference: the paper's upright state
    (l, gamma, phi) = (delta, 0, pi/2) at rest, built here from the config's delta."""
    model, cfg = minitaur
    X = x0_grid(model, cfg, [2.0, -1.0], [-3.0, 0.5], l0_error=0.0012)
    delta = cfg.parameters["delta"]
    want = np.array([[delta + 0.0012, math.radians(2.0), math.pi / 2 + math.radians(-3.0), 0, 0, 0],
                     [delta + 0.0012, math.radians(-1.0), math.pi / 2 + math.radians(0.5), 0, 0, 0]])
    np.testing.assert_allclose(X, want, rtol=0, atol=1e-15)


# -- design: ZOH and the certificate's loop --------------------------------------------------------

def test_c2d_is_the_zero_order_hold_of_scipy():
    """Defect: c2d by forward Euler (exact for the double integrator the older test used).
    Reference: scipy.signal.cont2discrete(method="zoh") on the Minitaur's A, B and on a random
    system with fast modes (where Euler is off by (A dt)^2 / 2)."""
    model, cfg = models.get("minitaur"), builtin("minitaur")
    A, B, _, _ = linearize(model).numeric(cfg.parameters)
    rng = np.random.default_rng(7)
    cases = [(A, B, cfg.dt), (rng.normal(0, 30, (4, 4)), rng.normal(0, 1, (4, 2)), 0.01)]
    for A_, B_, dt in cases:
        Ad, Bd = lqr.c2d(A_, B_, dt)
        Ad_ref, Bd_ref, *_ = scipy.signal.cont2discrete((A_, B_, np.eye(len(A_)), 0 * B_), dt, method="zoh")
        np.testing.assert_allclose(Ad, Ad_ref, rtol=1e-10, atol=1e-13)
        np.testing.assert_allclose(Bd, Bd_ref, rtol=1e-10, atol=1e-13)


def test_certificate_loop_is_the_zoh_loop_of_the_linearization(minitaur):
    """The certificate's sampled loop at the nominal plant against the symbolic linearization,
    scipy's ZOH and the header's gains: spectral radius to 1e-7 (the certificate differentiates
    numerically, step 1e-6: measured 2e-10); Euler would move it by ~1e-5."""
    model, cfg = minitaur
    design = design_controller(model, cfg)
    A, B, _, _ = linearize(model).numeric(cfg.parameters)
    Ad, Bd, *_ = scipy.signal.cont2discrete((A, B, np.eye(6), np.zeros((6, 2))), cfg.dt, method="zoh")
    rho = np.max(np.abs(np.linalg.eigvals(Ad - Bd @ design.gains)))
    euler = np.max(np.abs(np.linalg.eigvals(np.eye(6) + A * cfg.dt - B * cfg.dt @ design.gains)))
    cert = certificate(model, design, cfg.parameters)
    assert abs(cert.spectral_radius - rho) < 1e-7 < abs(euler - rho)


# -- design: the Kalman filter ---------------------------------------------------------------------

def test_process_noise_is_a_held_acceleration_over_one_period(minitaur):
    """Defect: the process-noise input matrix with dt^2 instead of dt^2 / 2. Reference: the ZOH
    of the pure double integrator q'' = a (expm of the augmented matrix): a held acceleration
    moves (q, q') by its input matrix G; W = G diag(sigma^2) G' / dt."""
    model, cfg = minitaur
    d = design_controller(model, cfg).lqr
    sigma = np.array([1.0, 2.0, 3.0])
    n, dt = 3, cfg.dt
    Ac = np.block([[np.zeros((n, n)), np.eye(n), np.zeros((n, n))],
                   [np.zeros((n, 2 * n)), np.eye(n)],
                   [np.zeros((n, 3 * n))]])
    G = sla.expm(Ac * dt)[:2 * n, 2 * n:]
    np.testing.assert_allclose(process_noise(model, cfg, d.Ad, d.Bd, sigma), G @ np.diag(sigma**2) @ G.T / dt,
                               rtol=1e-12, atol=0)


@pytest.mark.parametrize("gyro", [None, math.radians(0.005)])
def test_posterior_covariance_is_the_measurement_update_of_the_prior(minitaur, gyro):
    """Defect: the posterior covariance set to the prior. Reference: the measurement update
    P+ = P - P C' (C P C' + V)^-1 C P, and the time update back to the prior, Ad P+ Ad' + W = P."""
    from modelgen.sim import paper_sensors
    model, cfg = minitaur
    kf = kalman(model, cfg, design_controller(model, cfg).lqr, paper_sensors(9), gyro, (3.0, 3.0, 3.0))
    P = kf.P_prior
    post = P - P @ kf.C.T @ np.linalg.solve(kf.C @ P @ kf.C.T + kf.V, kf.C @ P)
    scale = np.abs(P).max()
    assert np.abs(kf.P_post - post).max() <= 1e-9 * scale
    assert np.abs(kf.Ad @ kf.P_post @ kf.Ad.T + kf.W - P).max() <= 1e-9 * scale
    assert np.abs(kf.P_post - P).max() > 1e-3 * scale  # the update matters


def test_the_filter_holds_a_constant_gyro_bias(minitaur, tmp_path):
    """Defect: the bias state dropped from the prediction. Reference: the physics: at rest upright
    with a constant gyro bias b, the estimate (0, ..., 0, b) reproduces every reading exactly, so
    it is the filter's fixed point (x+ = (I - L C) Ad x+ + L y), solved here from the filter's
    matrices; and the header's C filter (double) started there stays there over 100 ticks of
    those readings with the equilibrium input delivered."""
    model, cfg = minitaur
    text = cfg.text + '\n[estimator]\nkind = "kalman"\nprocess_noise = [1.0, 10.0, 10.0]\n'
    kcfg = load(model, text, "kalman.toml").with_scalar("double")
    design = design_controller(model, kcfg)
    kf = design.kalman
    b = GYRO_BIAS
    F = (np.eye(len(kf.Ad)) - kf.L @ kf.C) @ kf.Ad
    fixed = np.linalg.solve(np.eye(len(F)) - F, kf.L @ np.array([0.0, 0.0, 0.0, b]))
    np.testing.assert_allclose(fixed, [0, 0, 0, 0, 0, 0, b], rtol=0, atol=1e-9 * b)
    from modelgen.codegen import c_header
    header = tmp_path / f"{kcfg.prefix}.h"
    header.write_text(c_header(design)[0])
    lib = CLib(compile_library(header, kcfg.prefix, ["kalman"], tmp_path), "double")
    x_eq, u_eq = design.x_eq, design.u_eq
    m = [x_eq[0], x_eq[1], x_eq[2], b]
    xhat = np.r_[np.zeros(6), b]
    for _ in range(100):
        xhat = lib.kalman_tick(xhat, m, u_eq)
    np.testing.assert_allclose(xhat, [0, 0, 0, 0, 0, 0, b], rtol=0, atol=1e-12)


# -- design and codegen: the complementary pitch filter --------------------------------------------

def test_pitch_filter_weights_follow_tau_on_inconsistent_readings(minitaur, tmp_path):
    """Defect: the complementary filter's weights swapped (consistent IMU and gyro readings hide
    it). Reference: the filter's definition, phi_k = b (phi_k-1 + gyro dt) + (1 - b) phi_imu with
    b = tau / (tau + dt): the IMU reads a pitch 0.01 rad off while the gyro reads 0, so the
    estimate closes 1 - b^k of the gap after k ticks. The header's C step (double) and its Python
    reference against it."""
    model, cfg = minitaur
    tau = 1.0
    gcfg = load(model, cfg.text + f'\n[estimator]\nkind = "gyro"\npitch_filter_tau = {tau}\n', "gyro.toml")
    gcfg = gcfg.with_scalar("double")
    design = design_controller(model, gcfg)
    from modelgen.codegen import c_header
    header = tmp_path / f"{gcfg.prefix}.h"
    header.write_text(c_header(design)[0])
    lib = CLib(compile_library(header, gcfg.prefix, ["estimator", "estimator_reset", "estimator_state",
                                                     "controller_step_gyro"], tmp_path), "double")
    ref = ControllerStep(StepDesign.from_design(design))
    x_eq = design.x_eq
    th = np.ravel(ref.d.leg.inverse_numeric(x_eq[0], x_eq[1], x_eq[2]))
    off = 0.01
    est = lib.new_estimator()
    n_out = len(ref.d.safe_output)
    b = tau / (tau + gcfg.dt)
    for k in range(201):
        phi_imu = x_eq[2] + (off if k else 0.0)   # the first reading seeds the estimate at upright
        m = [th[0], th[1], phi_imu, 0.0]
        lib.controller_step(est, m, n_out)
        ref.step(m)
        want = x_eq[2] + off * (1 - b ** k)
        assert lib.estimator_state(est, 6)[2] == pytest.approx(want, abs=1e-12)
        assert ref.last_x[2] == pytest.approx(want, abs=1e-12)


# -- codegen: the emulator's cycle model ------------------------------------------------------------

SEQUENCE = """
    .syntax unified
    .cpu cortex-m4
    .fpu fpv4-sp-d16
    .thumb
    .text
    .global seq
    .type seq, %function
seq:
    vldr s0, [r0]
    vldr s1, [r0, #4]
    vdiv.f32 s2, s0, s1
    vsqrt.f32 s3, s2
    vfma.f32 s3, s0, s1
    vstr s3, [r1]
    push {r4, r5}
    pop {r4, r5}
    movs r0, #0
    bx lr
    .size seq, .-seq
"""
# Cortex-M4 TRM (r0p1, 3.3 and 7.2): VLDR 2, VLDR 2, VDIV 14, VSQRT 14, VFMA 3, VSTR 2,
# PUSH {2} 1 + 2, POP {2} 1 + 2, MOVS 1, BX 1; a taken branch adds the refill (the model's 2) and
# the flash wait states (2 at 72 MHz)
SEQUENCE_CYCLES = 2 + 2 + 14 + 14 + 3 + 2 + 3 + 3 + 1 + 1
TAKEN_BRANCH = 2 + 2


@pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="arm-none-eabi-gcc not installed")
def test_the_emulator_counts_the_trm_cycles_of_a_known_sequence(tmp_path):
    """Defect: the emulator counting one cycle per instruction. Reference: the TRM's timings of
    a hand-written sequence (10 instructions, 45 cycles; the next call's entry a taken branch)."""
    pytest.importorskip("unicorn")
    from modelgen.codegen.emulator import CortexM4
    from modelgen.codegen.firmware import CPU_FLAGS, LINKER_SCRIPT
    (tmp_path / "seq.s").write_text(SEQUENCE)
    subprocess.run(["arm-none-eabi-gcc", *CPU_FLAGS, "-nostdlib", "-nostartfiles", "-T", str(LINKER_SCRIPT),
                    str(tmp_path / "seq.s"), "-o", str(tmp_path / "seq.elf")], check=True, capture_output=True)
    cpu = CortexM4(tmp_path / "seq.elf")
    a, out = cpu.write_floats(0, [2.0, 8.0]), cpu.zero(64, 4)
    counts = []
    for _ in range(2):
        n0, c0 = cpu.count, cpu.cycles
        assert cpu.call("seq", a, out) == 0
        counts.append((cpu.count - n0, cpu.cycles - c0))
    assert cpu.read_floats(out, 1)[0] == 2.0 * 8.0 + math.sqrt(2.0 / 8.0)
    assert counts == [(10, SEQUENCE_CYCLES), (10, SEQUENCE_CYCLES + TAKEN_BRANCH)]


# -- verify ---------------------------------------------------------------------------------------

def test_verify_el_check_fails_when_the_paper_equation_loses_a_term(monkeypatch):
    """Defect: the Euler-Lagrange-vs-paper check returning PASS whatever it compares. Reference:
    the paper's eq. 14-16 with one term dropped in turn (centripetal, Coriolis, gravity): each
    variant fails the check and names its equation."""
    import sympy as sp
    model = models.get("minitaur")
    assert verify.el_matches_paper(model)[1] is True
    p = paper
    dropped = [(0, p.m * p.l * p.gamma_dot**2), (1, -2 * p.m * p.l * p.l_dot * p.gamma_dot),
               (2, -p.m * p.L * p.g / 2 * sp.cos(p.phi))]
    for i, term in dropped:
        eqs = list(p.EQUATIONS_OF_MOTION)
        lhs, rhs = eqs[i]
        eqs[i] = (sp.expand(lhs + term), rhs)
        assert sp.expand(eqs[i][0] - lhs) != 0
        monkeypatch.setattr(p, "EQUATIONS_OF_MOTION", tuple(eqs))
        name, ok, detail = verify.el_matches_paper(model)
        assert ok is False and f"eq. {14 + i}" in detail, (i, detail)
    monkeypatch.undo()
    assert verify.el_matches_paper(model)[1] is True


# -- studies: the design search -------------------------------------------------------------------

def test_the_search_score_is_measured_on_the_plant_with_the_mass_error(minitaur):
    """Defect: the design search's score ignoring the mass error. Reference: the certificate of
    the same design on the plant with m (1 + e), computed here: the score's sampled loop is that
    plant's, not the nominal one's."""
    from modelgen.studies.search import Conditions, score
    model, cfg = minitaur
    opts = StudyOptions(settings=SimSettings(t_final=0.5))
    cond = Conditions(mass_error=0.3)
    r = score(model, cfg, opts, cond)
    design = design_controller(model, controller_config(cfg, cond.sensors(cfg)))
    heavy = certificate(model, design, {**cfg.parameters, "m": 1.3 * cfg.parameters["m"]}).spectral_radius
    nominal = certificate(model, design, cfg.parameters).spectral_radius
    assert r.spectral_radius == pytest.approx(heavy, abs=1e-12)
    assert abs(heavy - nominal) > 1e-6
