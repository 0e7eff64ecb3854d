"""The toe's force affine in the inputs (symbolic.contact) and the projection that keeps the
contact (design.contact), against the recovery problem's CasADi force, the COM's measured
acceleration along a simulated motion, and scipy's constrained minimiser."""
from pathlib import Path

import numpy as np
import pytest
import scipy.integrate as si
import scipy.optimize as so

from modelgen.config import builtin
from modelgen.design.contact import ContactLimits, admissible_rows, project
from modelgen.errors import InputError
from modelgen.symbolic import models
from modelgen.symbolic.contact import toe_force
from modelgen.symbolic.kinematics import FiveBarLeg

ROOT = Path(__file__).resolve().parents[1]
ERR_NEWTON = 2e-6   # N, of a ~50 N force: measured up to 2.3e-7 (the extrapolation's h^4 remainder)


@pytest.fixture(scope="module")
def minitaur():
    model, cfg = models.get("minitaur"), builtin("minitaur")
    from modelgen.design.recovery import RecoveryProblem   # its CasADi ground force: another route
    return model, cfg, RecoveryProblem(model, cfg, compiled=False)


def _virtual(pb, cfg, x, tq):
    leg = FiveBarLeg(cfg.parameters["L1"], cfg.parameters["L2"])
    return pb.legs * np.ravel(leg.virtual_inputs_numeric(tq[0], tq[1], x[pb.index[0]]))


def test_the_toe_force_is_the_recovery_problems(minitaur):
    """At random states and torques: the same force as CasADi's forward dynamics and the COM's
    second time derivative (measured 1.8e-15 of its scale; allowed 1e-12), and affine in u."""
    model, cfg, pb = minitaur
    tf, values, rng = toe_force(model), dict(cfg.parameters), np.random.default_rng(1)
    for _ in range(30):
        x = pb.x_eq + rng.normal(size=6) * [0.02, 0.2, 0.2, 0.2, 1, 1]
        tq = rng.uniform(-3, 3, 2)
        ref = np.array(pb.grf(x, tq)).ravel()
        got = tf.force(x, _virtual(pb, cfg, x, tq), values)
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
        G, g0 = tf(x, values)
        u1, u2 = rng.normal(size=2), rng.normal(size=2)
        np.testing.assert_allclose(tf.force(x, u1 + 2 * u2, values), G @ u1 + 2 * G @ u2 + g0, rtol=1e-12)


def test_the_toe_force_is_newtons_on_a_simulated_motion(minitaur):
    """Along a motion integrated by scipy (DOP853, 1e-12) under held torques, m (a_com + g) from
    the COM's positions by central second differences is the toe force: their difference falls
    as h^2 (1 ms, 0.5 ms: the stencil's truncation, not the model), and Richardson's
    extrapolation of the two agrees within ERR_NEWTON."""
    import casadi as ca

    from modelgen.symbolic.numerics import to_casadi

    model, cfg, pb = minitaur
    tf, values = toe_force(model), dict(cfg.parameters)
    x_sx = ca.SX.sym("x", 6)
    com_e = [model.explicit(c).subs({model.symbol(k): v for k, v in values.items()}) for c in model.com]
    com = ca.Function("com_xy", [x_sx], [ca.vertcat(*to_casadi(com_e, list(model.states), [x_sx[i] for i in range(6)]))])
    tq = np.array([1.2, -0.8])
    x0 = pb.x_eq + np.array([0.01, 0.05, -0.04, 0.1, 0.3, -0.2])
    sol = si.solve_ivp(lambda t, x: np.array(pb.f(x, tq)).ravel(), (0, 0.1), x0, rtol=1e-12, atol=1e-12,
                       dense_output=True, method="DOP853")
    m, g = values[model.total_mass.name], values[model.gravity.name]

    def newton(t, h):
        c = [np.array(com(sol.sol(s))).ravel() for s in (t - h, t, t + h)]
        return m * ((c[0] - 2 * c[1] + c[2]) / h**2 + np.array([0.0, g]))

    for t in (0.03, 0.06, 0.09):   # within 0.1 s (the motion leaves the leg's reach by 0.15 s)
        x = sol.sol(t)
        force = tf.force(x, _virtual(pb, cfg, x, tq), values)
        e1, e2 = (np.abs(force - newton(t, h)).max() for h in (1e-3, 5e-4))
        err = np.abs(force - (4 * newton(t, 5e-4) - newton(t, 1e-3)) / 3).max()
        print(f"t = {t:g} s: {e1:.2e} N at h = 1 ms, {e2:.2e} at 0.5 ms, {err:.2e} extrapolated")
        assert 3.5 < e1 / e2 < 4.5
        assert err < ERR_NEWTON


def test_the_projection_is_the_nearest_admissible_torque():
    """Random polygons: the projection is admissible, the torque itself when admissible, and no
    farther than scipy's SLSQP optimum (which it beats or ties to 1e-7)."""
    rng = np.random.default_rng(7)
    lim = ContactLimits(mu=0.8, margin=0.05, floor=2.0, torque=3.5)
    seen = {"inside": 0, "projected": 0}
    for _ in range(200):
        G = rng.normal(size=(2, 2)) * [[10.0], [20.0]]
        g0 = np.array([rng.normal() * 5, 40 + 10 * rng.normal()])
        A, b = admissible_rows(G, g0, lim)
        tau = rng.uniform(-6, 6, 2)
        p, ok = project(tau, A, b)
        if not ok:
            continue
        assert np.all(A @ p <= b + 1e-7)
        if np.all(A @ tau <= b):
            assert np.array_equal(p, tau)
            seen["inside"] += 1
            continue
        seen["projected"] += 1
        res = so.minimize(lambda t: np.sum((t - tau) ** 2), np.clip(tau, -3.5, 3.5), jac=lambda t: 2 * (t - tau),
                          constraints=[{"type": "ineq", "fun": lambda t: b - A @ t, "jac": lambda t: -A}],
                          method="SLSQP", options={"ftol": 1e-14, "maxiter": 500})
        if res.success and np.all(A @ res.x <= b + 1e-7):
            assert np.sum((p - tau) ** 2) <= np.sum((res.x - tau) ** 2) + 1e-7
    assert seen["inside"] > 10 and seen["projected"] > 50


def test_an_empty_polygon_and_bad_limits_are_said():
    # a normal force that no admissible torque reaches: the floor above what the motors can give
    A, b = admissible_rows(np.eye(2), np.array([0.0, 1.0]), ContactLimits(0.8, 0.0, 100.0, 3.5))
    assert project(np.zeros(2), A, b) == (None, False)
    with pytest.raises(InputError, match="margin < mu"):
        ContactLimits(mu=0.5, margin=0.5, floor=0.0, torque=1.0)


# C step against the double reference where the contact stage acts, of the motor limit: measured
# over 1036 such ticks float 1.1e-4 (the float state's rounding moves the polygon's edges; a
# vertex moves with 1/det), double 2.0e-15; allowed about 10x
CONTACT_AGREEMENT = {"float": 1e-3, "double": 2e-14}
CONTACT_TABLE = "\n[contact]\nmu = 0.8\nmargin = 0.05\nnormal_floor = 2.0\n"


def _contact_config(extra=None, scalar="float"):
    """examples/minitaur_contact.toml, or the built-in config with the [contact] table ``extra``."""
    from modelgen.config import load, read_text

    text = read_text(ROOT / "examples" / "minitaur_contact.toml") if extra is None else \
        read_text(ROOT / "examples" / "minitaur.toml") + extra
    return load(models.get("minitaur"), text, "contact.toml").with_scalar(scalar)


@pytest.mark.parametrize("r_deg", [1.0, 1.5])
def test_the_flashed_step_keeps_the_toe_where_the_lqr_slips(r_deg):
    """Strict contact (a slip at mu = 0.8 or a liftoff fails the run), from r deg along 45 deg
    (leg and body leaning the same way), the simulator running the header's controller_step:
    the default LQR slips; the same design with [contact] converges (through the flashed step,
    measured: the same at 0.5 deg, and both fall at 2.0 deg)."""
    from modelgen.sim import SimSettings, program, simulate

    model = models.get("minitaur")
    outcome = {}
    for name, cfg in (("lqr", builtin("minitaur")), ("contact", _contact_config())):
        prog = program(model, cfg, settings=SimSettings(t_final=2.0, strict_contact=True))
        x0 = np.array(_x_eq(model, cfg), float)
        x0[1] += np.radians(r_deg * np.cos(np.radians(45.0)))
        x0[2] += np.radians(r_deg * np.sin(np.radians(45.0)))
        outcome[name] = simulate(prog, x0, 0).outcome
    assert outcome == {"lqr": "slipped", "contact": "converged"}


def _x_eq(model, cfg):
    from modelgen.symbolic.linearization import equilibrium_values

    return equilibrium_values(model, cfg.parameters)[0]


@pytest.mark.parametrize("scalar", ["float", "double"])
def test_the_header_moves_the_torques_into_the_cone(tmp_path, scalar):
    """The header's step on fast ramps (the fault-contract test's saturated set): where the
    reference's contact stage acts (CONTACT_LIMITED), the C step says so too, gives the same
    torques (within CONTACT_AGREEMENT of the motor limit), and the ground force of what it
    outputs is inside the cone mu - margin and above the floor (recomputed here by
    symbolic.contact)."""
    from c_harness import CLib, compile_library
    from test_c_header import functions_of
    from test_fault_contract import N_TICKS, measurement, step_states

    from modelgen.build import build_outputs
    from modelgen.codegen.reference import ControllerStep, S, StepDesign, motor_map
    from modelgen.design.controller import design_controller

    model, cfg = models.get("minitaur"), _contact_config(scalar=scalar)
    files, _ = build_outputs(model, cfg)
    header = tmp_path / "minitaur.h"
    header.write_text(files["minitaur.h"])
    lib = CLib(compile_library(header, "minitaur", functions_of(model, cfg), tmp_path), scalar)
    d = StepDesign.from_design(design_controller(model, cfg))
    tf, values, lim = toe_force(model), dict(cfg.parameters), d.contact
    rng, acted, worst = np.random.default_rng(5), 0, 0.0
    for x0 in step_states(d, rng, 60, (2.0, 10.0)):
        v0 = x0[d.n:] - d.x_eq[d.n:]
        ref, est = ControllerStep(d), lib.new_estimator()
        for k in range(N_TICKS):
            m = measurement(d, np.r_[x0[: d.n] + v0 * k / cfg.rate_hz, v0], scalar)
            want, st_ref = ref.step(m)
            got, st = lib.controller_step(est, m, 2)
            if not st_ref & S.CONTACT_LIMITED:
                continue
            acted += 1
            assert st & S.CONTACT_LIMITED, (k, hex(st), hex(st_ref))
            worst = max(worst, float(np.max(np.abs(got - want))) / d.motor_limit)
            x = ref.last_x
            gx, gy = tf.force(x, np.linalg.solve(motor_map(d, x[0]), got), values)
            assert gy >= lim.floor - 1e-3 and abs(gx) <= (lim.mu - lim.margin) * gy + 1e-3, (gx, gy)
    print(f"{scalar}: {acted} contact-limited ticks, worst |C - reference| {worst:.2e} of the motor limit")
    assert acted > 50 and worst <= CONTACT_AGREEMENT[scalar], (acted, worst)


def test_contact_is_refused_where_it_cannot_hold():
    """One line each: a model without the stance leg; margin not below mu; a floor above what
    the upright stance itself puts on the toe (about m g = 49 N)."""
    from modelgen.config import load, read_text
    from modelgen.design.controller import design_controller

    acrobot = models.get("acrobot")
    with pytest.raises(InputError, match=r"\[contact\] needs a stance model"):
        load(acrobot, read_text(ROOT / "examples" / "acrobot.toml") + CONTACT_TABLE, "a.toml")
    with pytest.raises(InputError, match=r"'contact.margin' must be in \[0, contact.mu\)"):
        _contact_config("\n[contact]\nmu = 0.5\nmargin = 0.5\n")
    cfg = _contact_config("\n[contact]\nnormal_floor = 60.0\n")
    with pytest.raises(InputError, match="not kept at the equilibrium itself"):
        design_controller(models.get("minitaur"), cfg)


@pytest.mark.slow
def test_contact_widens_the_strict_contact_basin(tmp_path):
    """The fig7 study's contact rows (16 directions, 0.1 deg, ideal sensors, the flashed step),
    the default design against the same design with [contact]: with strict contact the default
    holds 0.44 deg in its worst direction, with [contact] 1.56 (measured); here at least 3x, and
    with [contact] strict contact costs nothing against the pinned toe (within the resolution)."""
    import json

    from cli_runner import run_cli

    cfg = ROOT / "examples" / "minitaur_contact.toml"
    radius = {}
    for name, args in (("lqr", []), ("contact", [cfg])):
        r = run_cli("study", "fig7", *args, "--workers", "1", "--out", tmp_path / name)
        assert r.returncode == 0, r.stderr
        res = json.loads((tmp_path / name / "fig7_ground_reaction.json").read_text())
        radius[name] = {c["case"].split(":")[0]: c["radius_min_deg"] for c in res["cases"]}
    assert radius["contact"]["strict"] >= 3 * radius["lqr"]["strict"] > 0, radius
    assert abs(radius["contact"]["strict"] - radius["contact"]["pinned toe"]) <= 0.1 + 1e-9, radius
