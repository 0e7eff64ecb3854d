"""One entry of a recovery library (design.library, issue 24): a recovery of the physical-limit
problem stabilised by TVLQR at the loop's tick, tracked on the problem's own plant with ideal
state (the design layer's model of the controller, not the flashed step)."""
import dataclasses

import numpy as np
import pytest

from modelgen.config import builtin
from modelgen.design.contact import ContactLimits
from modelgen.design.library import Entry, Tracking, select, track, tracking
from modelgen.design.recovery import CONSERVATIVE, Method, RecoveryProblem
from modelgen.symbolic import models


@pytest.fixture(scope="module")
def planned():
    """A plan from 6 deg along 45 deg (the LQR's worst direction) made with margins the tracking
    may spend: friction mu 0.6 and 10 N of normal force (run at 0.8 and 2 N), 3.0 N m per motor
    (run at 3.5); and the problem the runs are judged by (the conservative set, the motors' limit)."""
    model, cfg = models.get("minitaur"), builtin("minitaur")
    plan = RecoveryProblem(model, dataclasses.replace(cfg, motor_torque_limit=3.0), Method(horizon=1.5),
                           dataclasses.replace(CONSERVATIVE, mu=0.6, normal_floor=10.0))
    rec = plan.solve(plan.initial_state(6.0, 45.0), kinds=("straight",))
    assert rec.feasible, rec.attempts
    judge = RecoveryProblem(model, cfg, Method(horizon=1.5), CONSERVATIVE)
    return plan, rec, tracking(plan, rec), judge


@pytest.mark.slow
def test_tracking_catches_with_strict_contact_where_the_lqr_falls(planned):
    """From 5.0-6.5 deg within 10 deg of the plan's direction the tracked plan with the contact
    polygon (design.contact: mu 0.8 - 0.05, 2 N) ends in the LQR's certified set and keeps the
    toe's force in the cone throughout (measured: 12 of 12 starts over 5.0, 5.5, 6.0, 6.5 deg x
    35, 45, 55 deg, least friction margin 1.0 N); clamped instead of projected, the runs off the
    plan slip (measured 5.0 deg along 45: -12 N); the upright LQR alone catches none of them
    (its worst-direction radius is 1.9 deg, pinned)."""
    plan, rec, tr, judge = planned
    polygon = ContactLimits(0.8, 0.05, 2.0, judge.cfg.motor_torque_limit)
    for r, d in ((5.0, 45.0), (6.0, 35.0), (6.5, 55.0)):
        x0 = judge.initial_state(r, d)
        run = track(judge, tr, x0, 3.0, contact=polygon)
        assert run.caught and run.strict and run.least_friction_margin_N > 0, (r, d, run)
        assert not track(judge, None, x0, 3.0).caught, (r, d)
    clamped = track(judge, tr, judge.initial_state(5.0, 45.0), 3.0)
    assert clamped.caught and not clamped.strict and clamped.least_friction_margin_N < -1.0, clamped


@pytest.mark.slow
def test_the_law_reproduces_its_own_plan_and_hands_over(planned):
    """From the plan's own start the law's torques are the plan's (the state is the nominal), the
    nominal ends in the LQR's certified set, and the tracked run from the plan's start, handed
    over to the upright LQR, ends there too."""
    plan, rec, tr, judge = planned
    assert tr.ticks == round(1.5 / plan.cfg.dt) and tr.K.shape == (tr.ticks, 2, 6)
    np.testing.assert_array_equal(tr.torques(0, tr.x[0]), tr.tau[0])
    assert plan.V(tr.x[-1]) <= plan.certificate.level
    assert track(plan, tr, rec.x0, 3.0).caught
    # time-varying: the gains along the swing are not the end's (measured: |K_0 - K_N| is 2.1 |K_N|)
    assert np.linalg.norm(tr.K[0] - tr.K[-1]) > 0.1 * np.linalg.norm(tr.K[-1])


def test_a_stored_table_is_float32_at_its_knots_and_linear_between():
    """stored(knot): gains and nominal state at every knot-th tick (and the last) rounded to
    float32, linear interpolation between; the planned torques kept; words() counts what a
    header would hold (a knot every 10 ms: 11 kB for a 1.5 s plan's 6-state, 2-torque law)."""
    rng = np.random.default_rng(1)
    N, nx = 1500, 6
    tau = np.repeat(rng.uniform(-3, 3, (75, 2)), 20, axis=0)   # constant over 20 ms intervals
    tr = Tracking(np.zeros(nx), 1e-3, rng.normal(size=(N + 1, nx)), tau, rng.normal(size=(N, 2, nx)),
                  np.zeros((N + 1, nx, nx)))
    st = tr.stored(10)
    knots = list(range(0, N, 10)) + [N - 1]
    np.testing.assert_array_equal(st.K[knots], tr.K[knots].astype(np.float32).astype(float))
    k = 15   # halfway between the knots 10 and 20
    np.testing.assert_allclose(st.K[k], (st.K[10] + st.K[20]) / 2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(st.x[k], (st.x[10] + st.x[20]) / 2, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(st.tau, tau.astype(np.float32).astype(float))
    assert st.words() == (12 + 6) * (150 + 1) + 75 * 2
    assert 4 * st.words() / 1024 == pytest.approx(11.2, abs=0.1)


def _entry(x0, S, rho):
    nx = len(x0)
    tr = Tracking(np.asarray(x0, float), 1e-3, np.tile(x0, (3, 1)), np.zeros((2, 2)), np.zeros((2, 2, nx)),
                  np.tile(S, (3, 1, 1)))
    return Entry(tr, rho)


def test_select_takes_the_deepest_funnel_or_none():
    """A start joins the entry whose funnel (cost-to-go <= rho) holds it most deeply, relative to
    rho; outside every funnel, or in one whose level is 0 (no sampled start caught), none."""
    S = np.eye(2)
    a, b, c = _entry([0.0, 0.0], S, 1.0), _entry([1.0, 0.0], S, 4.0), _entry([0.5, 0.0], S, 0.0)
    assert select([a, b, c], [0.2, 0.0]) == 0          # 0.04 / 1 against 0.64 / 4
    assert select([a, b, c], [0.9, 0.0]) == 1          # 0.81 / 1 against 0.01 / 4
    assert select([a, b, c], [0.5, 0.0]) == 1          # c holds nothing: rho 0
    assert select([a, b, c], [5.0, 0.0]) is None       # outside both


def test_the_funnel_level_stops_at_the_first_failure(monkeypatch):
    """funnel_level: the starts by cost-to-go; rho is the last caught cost before the nearest
    failure, not the largest caught one (a caught start beyond a failure does not widen it)."""
    import modelgen.design.library as lib

    S = np.eye(1)
    e = _entry([0.0], S, 0.0).tracking
    caught_at = {0.1: True, 0.2: True, 0.3: False, 0.4: True}
    monkeypatch.setattr(lib, "track", lambda pb, tr, x0, t, contact=None: lib.Run(
        caught_at[round(float(x0[0]), 6)], caught_at[round(float(x0[0]), 6)], 1.0, 1.0))
    starts = [np.array([v]) for v in (0.4, 0.1, 0.3, 0.2)]
    assert lib.funnel_level(None, e, starts, 1.0) == pytest.approx(0.2**2)
    caught_at[0.3] = True
    assert lib.funnel_level(None, e, starts, 1.0) == pytest.approx(0.4**2)
    caught_at[0.1] = False
    assert lib.funnel_level(None, e, starts, 1.0) == 0.0
