"""The toe's force affine in the inputs (symbolic.contact) and the projection that keeps the
contact (design.contact), against the recovery problem's CasADi force, the COM's measured
acceleration along a simulated motion, and scipy's constrained minimiser."""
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

ERR_NEWTON = 2e-6   # N, of a ~50 N force: measured up to 2.3e-7 (the extrapolation's h^4 remainder)


@pytest.fixture(scope="module")
def minitaur():
    model, cfg = models.get("minitaur"), builtin("minitaur")
    from modelgen.studies.recoverable import RecoveryProblem   # its CasADi ground force: another route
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
