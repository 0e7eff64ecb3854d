"""The physical limit (issue 12, section 1): recoveries by trajectory optimisation, each checked
against the model independently of the optimiser."""
import dataclasses

import numpy as np
import pytest

from modelgen.config import builtin
from modelgen.studies.recoverable import RecoveryProblem, check_recovery
from modelgen.symbolic import models


@pytest.fixture(scope="module")
def problem():
    return RecoveryProblem(models.get("minitaur"), builtin("minitaur"))


@pytest.mark.slow
def test_recovery_found_and_every_constraint_holds(problem):
    """4 deg of pure pitch error (the LQR's basin is about 2 deg in its worst directions): a
    recovery exists; torques within the motor limit, normal force >= 0 and friction cone at the
    nodes, leg in reach, body above ground, the end inside the LQR's certified set; replayed
    interval by interval by an adaptive integrator within 1e-5 (measured 2e-7 at 2 deg, 1.6e-3
    at 8 deg); the closed-loop simulator converges from where it ends."""
    rec = problem.solve(problem.initial_state(4.0, 90.0))
    assert rec.feasible, rec.status
    cfg, il, ig, ip = problem.cfg, *problem.index
    assert np.max(np.abs(rec.torques)) <= cfg.motor_torque_limit * (1 + 1e-7)
    for k in range(problem.intervals):
        g = np.array(problem.grf(rec.x[k], rec.torques[k])).ravel()
        assert g[1] >= -1e-6 and abs(g[0]) <= problem.ground.mu * g[1] + 1e-6
    L1, L2, L = (cfg.parameters[k] for k in ("L1", "L2", "L"))
    assert np.all(rec.x[:, il] >= L2 - L1 + problem.ground.reach_margin - 1e-9)
    assert np.all(rec.x[:, il] * np.cos(rec.x[:, ig]) >= -1e-9)
    assert np.all(rec.x[:, il] * np.cos(rec.x[:, ig]) + L * np.sin(rec.x[:, ip]) >= -1e-9)
    assert rec.terminal_V <= problem.certificate.level * (1 + 1e-6)
    np.testing.assert_allclose(rec.x[0], problem.initial_state(4.0, 90.0), rtol=0, atol=1e-12)
    chk = check_recovery(problem, rec)
    assert chk["max_interval_defect"] < 1e-5, chk
    assert chk["handover_outcome"] == "converged"


@pytest.mark.slow
def test_the_friction_cone_binds_and_holds(problem):
    """6 deg at 45 deg: the recovery needs all the friction mu = 0.8 gives (a problem without the
    cone went beyond it): |GRF_x| / GRF_y reaches mu and exceeds it at neither end of any interval
    (the strict problem, since issue 23; the loose one, the start of each interval only, reached
    0.91 at interval ends here)."""
    rec = problem.solve(problem.initial_state(6.0, 45.0))
    assert rec.feasible, rec.status
    mu = problem.ground.mu
    worst = 0.0
    for end in (0, 1):  # at both ends of every interval, under its held torque
        g = np.array([np.array(problem.grf(rec.x[k + end], rec.torques[k])).ravel() for k in range(problem.intervals)])
        ratio = np.abs(g[:, 0]) / g[:, 1]
        assert np.all(g[:, 1] > 0) and ratio.max() <= mu * (1 + 1e-6), end
        worst = max(worst, ratio.max())
    assert worst >= mu * (1 - 1e-4)  # it binds
    # the loose problem (the start of each interval only) exceeds the cone at interval ends here
    loose = problem._solve_in(problem.loose, rec.x0, None)
    g = np.array([np.array(problem.grf(loose.x[k + 1], loose.torques[k])).ravel() for k in range(problem.intervals)])
    assert loose.feasible and (np.abs(g[:, 0]) / g[:, 1]).max() > mu * 1.05


@pytest.mark.slow
def test_a_recovery_the_true_dynamics_do_not_follow_is_rejected(problem):
    """A solve counts only if an adaptive replay of each interval lands on the next node within
    REPLAY_TOL (one at T = 1.5 s had a defect of 9.2 and was accepted: issue 23). The 4 deg
    recovery replays within 1e-5; a node moved by 0.05 is a defect the check reports."""
    from modelgen.studies.recoverable import REPLAY_TOL
    rec = problem.solve(problem.initial_state(4.0, 90.0))
    assert rec.feasible and problem.replay_defect(rec.x, rec.torques) < 1e-5
    bad = rec.x.copy()
    bad[50, 2] += 0.05
    assert problem.replay_defect(bad, rec.torques) > REPLAY_TOL


@pytest.mark.slow
def test_no_recovery_beyond_what_the_motors_can_do(problem):
    """45 deg of pitch error is beyond the 3.5 N m hip motors (found limit about 11 deg); with
    motors 20x stronger the same start is recoverable: the torque limit is what binds."""
    x0 = problem.initial_state(45.0, 90.0)
    assert not problem.solve(x0).feasible
    cfg = builtin("minitaur")
    strong = RecoveryProblem(models.get("minitaur"), dataclasses.replace(cfg, motor_torque_limit=20 * cfg.motor_torque_limit))
    assert strong.solve(strong.initial_state(15.0, 90.0)).feasible
    assert not problem.solve(problem.initial_state(15.0, 90.0)).feasible
