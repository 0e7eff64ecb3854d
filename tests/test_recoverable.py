"""The physical limit (issues 12 and 23): recoveries by trajectory optimisation, each checked
against the model independently of the optimiser, and the search that turns them into a limit."""
import dataclasses
import functools
import tomllib

import numpy as np
import pytest

from modelgen.config import builtin, load, read_text
from modelgen.errors import InputError
from modelgen.sim import SimSettings, program, simulate
from modelgen.design import replay
from modelgen.studies import limit
from modelgen.studies.limit import RayLimit, converged_limit, mirror_sources, ray_limit, ray_limits
from modelgen.design.mirror import mirrored, problem_mirror
from modelgen.design.recovery import CONSERVATIVE, PERMISSIVE, Method, RecoveryProblem
from modelgen.studies.search import Conditions
from modelgen.symbolic import models


@pytest.fixture(scope="module")
def problem():
    return RecoveryProblem(models.get("minitaur"), builtin("minitaur"))


@pytest.fixture(scope="module")
def conservative():
    return RecoveryProblem(models.get("minitaur"), builtin("minitaur"), admissible=CONSERVATIVE)


def node_checks(problem, rec, tol=1e-6):
    """The constraints at every node and at both ends of every RK4 step, recomputed here, within
    IPOPT's acceptable constraint violation (1e-6)."""
    cfg, ad, (il, ig, ip) = problem.cfg, problem.admissible, problem.index
    s = problem.substeps
    assert np.max(np.abs(rec.torques)) <= cfg.motor_torque_limit * (1 + 1e-7)
    for j in range(len(rec.t) - 1):
        for xe in (rec.x[j], rec.x[j + 1]):
            g = np.array(problem.grf(xe, rec.torques[j // s])).ravel()
            assert g[1] >= ad.normal_floor - tol and abs(g[0]) <= ad.mu * g[1] + tol, j
    L1, L2, L = (cfg.parameters[k] for k in ("L1", "L2", "L"))
    assert np.all(rec.x[:, il] >= L2 - L1 + ad.reach_margin - tol)
    assert np.all(rec.x[:, il] <= L2 + L1 - ad.reach_margin + tol)
    hip = rec.x[:, il] * np.cos(rec.x[:, ig])
    assert np.all(hip >= ad.body_clearance - tol) and np.all(hip + L * np.sin(rec.x[:, ip]) >= ad.body_clearance - tol)
    assert rec.terminal_V <= problem.certificate.level + tol


@pytest.mark.slow
def test_recovery_found_and_every_constraint_holds(problem):
    """4 deg of pure pitch error (the LQR's basin is about 2 deg in its worst directions): a
    recovery exists; every constraint holds at the nodes (recomputed here) and along the
    adaptive replay within the tolerances; the replay lands on every node within 1e-5 (measured
    about 1e-7); the closed-loop simulator (the generated C controller) converges from its end."""
    x0 = problem.initial_state(4.0, 90.0)
    rec = problem.solve(x0)
    assert rec.feasible, rec.attempts
    np.testing.assert_allclose(rec.x[0], x0, rtol=0, atol=1e-12)
    node_checks(problem, rec)
    m = replay.margins(problem, rec)
    assert m["defect"] < 1e-5 and not replay.violations(m), m
    prog = program(problem.model, problem.cfg, settings=SimSettings(t_final=3.0))
    assert simulate(prog, rec.x[-1], 0).outcome == "converged"


@pytest.mark.slow
def test_the_friction_cone_binds_and_holds_between_the_nodes(problem):
    """6 deg at 45 deg: the recovery needs all the friction mu = 0.8 gives: |GRF_x| / GRF_y reaches
    mu at some node, and on the adaptive replay between the nodes it exceeds the cone by less
    than the 1 N tolerance (the node-wise problem of issue 12 exceeded it by 3.6 N here, 8.4 N at
    7.5 deg). The same recovery judged with mu = 0.7 is rejected: the check has the power to."""
    rec = problem.solve(problem.initial_state(6.0, 45.0))
    assert rec.feasible, rec.attempts
    node_checks(problem, rec)
    s = problem.substeps
    g = np.array([np.array(problem.grf(rec.x[j + e], rec.torques[j // s])).ravel()
                  for j in range(len(rec.t) - 1) for e in (0, 1)])   # both ends of every step
    assert (np.abs(g[:, 0]) / g[:, 1]).max() >= problem.admissible.mu * (1 - 1e-4)   # it binds
    assert rec.margins["friction_N"] >= -replay.TOLERANCES["friction_N"]
    assert "friction_N" in replay.violations(replay.margins(_with_admissible(problem, mu=0.7), rec))


def test_the_ground_force_is_bounded_at_both_ends_of_every_step_once(problem):
    """The NLP's normal-force and friction rows, evaluated at a random point: every (node, held
    torque) pair at either end of an RK4 step has its ground force among them, and no pair twice
    (inside a control interval a step's end is the next step's start under the same torque: one
    row, not a duplicate that makes the active set degenerate)."""
    import casadi as ca

    N, s, nx = problem.intervals * problem.substeps, problem.substeps, len(problem.model.states)
    rng = np.random.default_rng(3)
    xs = problem.x_eq + rng.normal(scale=0.01, size=(N + 1, nx))
    ts = rng.uniform(-1.0, 1.0, size=(problem.intervals, 2))
    g = np.array(ca.Function("g", [problem._nlp["x"], problem._nlp["p"]], [problem._nlp["g"]])(
        np.r_[xs.ravel(), ts.ravel()], xs[0])).ravel()
    rows, at = {}, 0
    for b in problem._blocks:
        rows[b.name], at = (b, g[at:at + b.rows]), at + b.rows
    normal = np.r_[rows["normal@start"][1], rows["normal@end"][1]]
    # friction: -mu GRF_y - GRF_x <= 0 and GRF_x - mu GRF_y <= 0 (CasADi's rows of the double bound)
    friction = np.vstack([b.table(v) for b, v in (rows["friction@start"], rows["friction@end"])])
    ends = sorted({(j + e, j // s) for j in range(N) for e in (0, 1)})
    G = np.array([np.array(problem.grf(xs[j], ts[k])).ravel() for j, k in ends])
    mu = problem.admissible.mu
    assert np.all(np.isfinite(G)) and len(normal) == len(ends) == N + problem.intervals
    np.testing.assert_allclose(np.sort(normal), np.sort(G[:, 1]), rtol=1e-12, atol=1e-9)
    want = np.c_[-mu * G[:, 1] - G[:, 0], G[:, 0] - mu * G[:, 1]]
    np.testing.assert_allclose(friction[np.lexsort(friction.T[::-1])], want[np.lexsort(want.T[::-1])], rtol=1e-12,
                               atol=1e-9)


def _with_admissible(problem, **changes):
    """The same problem judged by another admissible set (the replay reads only these fields)."""
    import copy
    other = copy.copy(problem)
    other.admissible = dataclasses.replace(problem.admissible, **changes)
    return other


@pytest.mark.slow
def test_a_recovery_the_true_dynamics_do_not_follow_is_rejected(problem):
    """A solve counts only if the adaptive replay lands on each node within the tolerance (one at
    T = 1.5 s had a defect of 9.2 and was accepted: issue 23): a node moved by 0.05 is reported."""
    rec = problem.solve(problem.initial_state(4.0, 90.0))
    bad = dataclasses.replace(rec, x=rec.x.copy())
    bad.x[200, 2] += 0.05
    m = replay.margins(problem, bad)
    assert m["defect"] >= 0.05 * 0.99 and "defect" in replay.violations(m)


@pytest.mark.slow
def test_the_conservative_set_is_stricter_than_the_permissive(problem, conservative):
    """The conservative set (pitch within 45 deg, 5 cm clearance, 5 N of toe load) holds on its
    own recoveries' replays, and a permissive recovery near the permissive limit breaks it (the
    permissive recoveries unload the toe and swing the body far)."""
    cons = conservative
    rec = cons.solve(cons.initial_state(4.0, 45.0))
    assert rec.feasible, rec.attempts
    node_checks(cons, rec)
    assert rec.margins["pitch_deg"] >= -0.1 and rec.margins["normal_N"] >= -1.0
    assert replay.worst_pitch_deg(cons, rec) <= 45.0 + 1e-6
    wide = problem.solve(problem.initial_state(8.0, 45.0))
    assert wide.feasible, wide.attempts
    assert replay.violations(replay.margins(_with_admissible(problem, **{
        k: getattr(CONSERVATIVE, k) for k in ("body_clearance", "normal_floor", "max_pitch_deg")}), wide))


@pytest.mark.slow
def test_no_recovery_beyond_what_the_motors_can_do_after_every_start(problem):
    """45 deg of pitch error is beyond the 3.5 N m hip motors: every start (the 4 deg recovery
    continued, the straight line, the clamped LQR) fails and each status is kept; the 4 deg
    recovery already uses the motors' full torque (the limit binds)."""
    warm = problem.solve(problem.initial_state(4.0, 90.0))
    assert warm.feasible and warm.margins["torque_Nm"] < 1e-3
    rec = problem.solve(problem.initial_state(45.0, 90.0), warm)
    assert not rec.feasible
    assert [a[0] for a in rec.attempts] == ["continuation", "straight", "lqr"]
    assert all(a[1] not in ("Solve_Succeeded", "Solved_To_Acceptable_Level") for a in rec.attempts)


@pytest.mark.slow
def test_the_mirrored_recovery_is_the_mirror_directions_own(conservative):
    """The symmetry lever: the mirror of a recovery along 45 deg is what IPOPT finds along 225 deg
    from the mirrored starts (same iterations, same nodes), and it holds every constraint."""
    problem = conservative
    pm, _ = problem_mirror(problem)
    assert pm is not None and pm.direction(45.0) == 225.0 and pm.direction(315.0) == 135.0
    rec = problem.solve(problem.initial_state(4.0, 45.0))
    image = mirrored(problem, rec)
    direct = problem.solve(problem.initial_state(4.0, 225.0))
    assert rec.feasible and image.feasible and direct.feasible
    assert np.allclose(image.x[0], problem.initial_state(4.0, 225.0), rtol=0, atol=1e-12)
    assert direct.iterations == rec.iterations
    # measured 1e-13 apart (round-off); a wrong motor map or state sign is O(0.1)
    assert np.max(np.abs(direct.x - image.x)) < 1e-9 and np.max(np.abs(direct.torques - image.torques)) < 1e-9
    node_checks(problem, image)
    assert image.margins == pytest.approx(rec.margins, rel=1e-6, abs=1e-9)   # its own replay, the same margins


def test_only_directions_whose_mirror_is_searched_are_mirrored(problem):
    dirs = [22.5 * k for k in range(16)]
    assert mirror_sources(problem, dirs) == {i + 8: i for i in range(8)}
    assert mirror_sources(problem, [0.0, 90.0, 180.0, 315.0]) == {2: 0}
    plain = dataclasses.replace(problem.model, extras={k: v for k, v in problem.model.extras.items() if k != "mirror"})
    other = RecoveryProblem(plain, problem.cfg)
    pm, why_not = problem_mirror(other)
    assert pm is None and "declares no mirror" in why_not
    assert mirror_sources(other, dirs) == {}


@pytest.mark.slow
def test_a_mirrored_ray_is_the_ray_searched(conservative):
    problem = conservative
    kw = dict(r_start=2.0, r_max=6.0, resolution=1.0)
    searched = ray_limit(problem, 225.0, **kw)
    rays = ray_limits(problem.model, problem.cfg, [45.0, 225.0], problem_kw={"admissible": CONSERVATIVE},
                      symmetric=True, **kw)
    assert rays[1].mirror_of == 45.0 and rays[0].mirror_of is None
    # the same maximum to round-off (the mirrored problem's iterates are the mirror images, 1e-13 apart)
    assert rays[1].radius_deg == pytest.approx(searched.radius_deg, abs=1e-9)
    assert rays[1].first_failure_deg == pytest.approx(searched.first_failure_deg, abs=1e-9)
    # the same starts and verdicts (the clamped LQR's rollout is mirrored to round-off, so IPOPT's
    # iteration counts from it may differ: 141 against 146 measured)
    assert [[a[:2] for a in s["attempts"]] for s in rays[1].solves] == \
        [[a[:2] for a in s["attempts"]] for s in searched.solves]
    assert rays[1].recovery.feasible


def test_the_method_must_divide_evenly():
    """A horizon that is not a whole number of control intervals (or an interval of RK4 steps) is
    refused in one line, not rounded."""
    with pytest.raises(InputError, match="whole number"):
        Method(horizon=1.0, control_interval=0.03).intervals
    with pytest.raises(InputError, match="whole number"):
        Method(control_interval=0.02, step=0.003).substeps
    for bad in (float("nan"), 0.0, -1.0, float("inf")):
        with pytest.raises(InputError, match="positive, finite"):
            Method(horizon=bad).intervals
    assert (Method().intervals, Method().substeps) == (50, 4)


@pytest.fixture(scope="module")
def farthest_45(conservative):
    """The farthest conservative recovery along 45 deg (the worst direction) at the study's first
    stage, from the straight line and the clamped LQR."""
    return ray_limit(conservative, 45.0, r_start=2.0)


@pytest.mark.slow
def test_the_farthest_start_is_where_the_fixed_start_problem_stops(conservative, farthest_45):
    """The farthest-start problem against the fixed-start one, an independent formulation of the
    same question: just inside its error (0.05 deg) a recovery is found from the straight line,
    0.05 deg beyond it none from any start (the farthest recovery continued, the straight line,
    the clamped LQR; a regulariser biasing the maximum by 0.1 deg fails this). Both starts of the farthest search reach the same maximum (measured 1e-12
    apart); its recovery starts on the ray and holds every constraint."""
    problem, ray = conservative, farthest_45
    rec, r = ray.recovery, ray.radius_deg
    assert rec.feasible and not replay.violations(rec.margins) and 5.0 < r < 8.0
    assert [sv["attempts"][0][0] for sv in ray.solves] == ["straight", "lqr"]
    found = [sv["r_deg"] for sv in ray.solves if sv["feasible"]]
    assert len(found) == 2 and max(found) - min(found) < 1e-6
    np.testing.assert_allclose(rec.x[0], problem.initial_state(r, 45.0), rtol=0, atol=1e-7)
    node_checks(problem, rec)
    inside = problem.solve(problem.initial_state(r - 0.05, 45.0), kinds=("straight",))
    assert inside.feasible, inside.attempts
    beyond = problem.solve(problem.initial_state(r + 0.05, 45.0), rec)
    assert not beyond.feasible and [a[0] for a in beyond.attempts] == ["continuation", "straight", "lqr"]


@pytest.mark.slow
def test_a_sweep_solves_only_new_starts_and_more_effort_only_the_failed(conservative, farthest_45):
    """Searched again under the same problem (the sweep), a ray solves only starts it has not
    solved (a neighbour's recovery) and keeps the farther answer; under more IPOPT effort only its
    failed starts are solved again (a converged start's path does not depend on the caps)."""
    from modelgen.design.recovery import SOLVED_BEFORE

    problem, ray = conservative, farthest_45
    nb = ray_limit(problem, 22.5, r_start=2.0)
    again = ray_limit(problem, 45.0, seed=ray, trusted=True, neighbours=[nb, ray])
    new = [sv["attempts"][0] for sv in again.solves[len(ray.solves):]]
    # a neighbour's multipliers are another manoeuvre's: cold (farthest.warm_from)
    assert [a[0] for a in new] == ["neighbour", "neighbour"] and new[0][2] > 0
    assert again.radius_deg >= ray.radius_deg
    twice = ray_limit(problem, 45.0, seed=again, trusted=True, neighbours=[nb])
    assert [sv["attempts"][0][1:] for sv in twice.solves[len(again.solves):]] == [(SOLVED_BEFORE, 0)]
    assert twice.radius_deg == again.radius_deg
    failed = dataclasses.replace(again, failed=(("straight", 40.0, None),))
    more = ray_limit(problem, 45.0, seed=failed, same_method=True)
    assert [sv["attempts"][0][0] for sv in more.solves[len(again.solves):]] == ["straight"]
    assert more.radius_deg >= again.radius_deg


def test_multipliers_mapped_onto_their_own_problem_are_themselves():
    """warmstart.mapped onto the blocks and method they came from is the identity, bit for bit,
    in every layout (vec of a matrix, sub-blocks of a double inequality) and density."""
    from modelgen.design.warmstart import Block, Duals, lengths, mapped

    m = Method(horizon=0.04, control_interval=0.02, step=0.01)
    t = (0.0, 0.01, 0.02, 0.03, 0.04)
    blocks = (Block("start", (0.0,), 3, True, None), Block("dynamics", t[1:], 3, True, None),
              Block("torque", (0.0, 0.02), 2, True, "interval"), Block("friction@start", t[:-1], 2, False, "step"),
              Block("terminal", (0.04,), 1, True, None))
    lam = np.random.default_rng(1).normal(size=sum(b.rows for b in blocks))
    src = Duals(blocks, lam, lengths(m))
    assert np.array_equal(mapped(src, blocks, m), lam)
    # on a grid of half the step: a step density halves, an interval's and the costate do not
    fine = Method(horizon=0.04, control_interval=0.02, step=0.005)
    tf = tuple(np.arange(9) * 0.005)
    out = mapped(src, (Block("friction@start", tf[:-1], 2, False, "step"), Block("torque", (0.0, 0.02), 2, True,
                                                                                      "interval")), fine)
    fr = blocks[3].table(lam[19:27])
    np.testing.assert_allclose(out[:16].reshape(2, 8).T[::2], fr / 2, rtol=1e-15)
    np.testing.assert_array_equal(out[16:], lam[15:19])


@pytest.mark.slow
def test_a_warm_start_reaches_the_cold_maximum_in_fewer_iterations(conservative, farthest_45):
    """The farthest recovery at 5 ms continued onto the grid of half the step, from the same
    primal guess: warm (its multipliers mapped, farthest.WARM_START) it reaches the maximum the
    cold start reaches (measured 5e-7 deg apart) in under half the iterations (21 against 73),
    and the mapped costate is within 3 % of the one the finer problem solves for (measured 1.3 %;
    the inequalities' multipliers sit at a few active nodes, interpolation smears them)."""
    from modelgen.design import farthest
    from modelgen.design.warmstart import mapped

    src = farthest_45.recovery
    fine = RecoveryProblem(models.get("minitaur"), builtin("minitaur"), Method(1.0, 0.02, 0.0025),
                           admissible=CONSERVATIVE)
    assert farthest.warm_from(fine, "continuation", src) is src.duals
    assert farthest.warm_from(fine, "neighbour", src) is None
    xs, ts = fine.guess(fine.initial_state(src.r_deg, 45.0), "continuation", src)
    cold = farthest.solve(fine, 45.0, xs, ts, src.r_deg)
    warm = farthest.solve(fine, 45.0, xs, ts, src.r_deg, duals=src.duals)
    assert cold.feasible and warm.feasible and abs(warm.r_deg - cold.r_deg) < 1e-5
    assert warm.iterations < cold.iterations / 2, (warm.iterations, cold.iterations)
    blocks = farthest.nlp(fine)[2]
    at = sum(b.rows for b in blocks[:[b.name for b in blocks].index("dynamics")])
    n = blocks[[b.name for b in blocks].index("dynamics")].rows
    guess, true = mapped(src.duals, blocks, fine.method)[at:at + n], cold.duals.lam_g[at:at + n]
    assert np.linalg.norm(guess - true) < 0.03 * np.linalg.norm(true)
    # a recovery over a shorter horizon says nothing past its end: cold
    longer = RecoveryProblem(models.get("minitaur"), builtin("minitaur"), Method(1.5, 0.02, 0.005),
                             admissible=CONSERVATIVE, compiled=False)
    assert farthest.warm_from(longer, "continuation", src) is None
    # nor do another admissible set's multipliers (other bounds bind): cold
    other = RecoveryProblem(models.get("minitaur"), builtin("minitaur"), Method(1.0, 0.02, 0.0025), compiled=False)
    assert src.duals.admissible == CONSERVATIVE and farthest.warm_from(other, "continuation", src) is None


@pytest.mark.slow
def test_the_convergence_table_has_every_knob():
    """converged_limit on one direction, coarse: the first horizon searched and the next checked,
    then the control interval, the step and the regulariser checked halved and IPOPT's effort
    doubled, each with its change; converged only if every change is within the resolution."""
    model, cfg = models.get("minitaur"), builtin("minitaur")
    # r_max 4 deg (recoverable at every knob): the table's plumbing, every stage at the bound
    lim = converged_limit(model, cfg, [90.0], Method(horizon=1.0), resolution=2.0, horizon_factors=(1.0, 1.5),
                          r_start=4.0, r_max=4.0)
    knobs = [(s.knob, s.check, s.method.horizon, s.method.control_interval, s.method.step, s.regulariser,
              s.effort["max_iter"], s.effort["max_resto_iter"]) for s in lim.stages]
    # each knob moved nothing (r_max): one check each, the first stage's setting kept
    assert knobs == [("horizon", False, 1.0, 0.02, 0.005, 0.01, 300, 30), ("horizon", True, 1.5, 0.02, 0.005, 0.01, 300, 30),
                     ("control interval", True, 1.0, 0.01, 0.005, 0.01, 300, 30),
                     ("step", True, 1.0, 0.02, 0.0025, 0.01, 300, 30),
                     ("regulariser", True, 1.0, 0.02, 0.005, 0.005, 300, 30),
                     ("IPOPT effort", False, 1.0, 0.02, 0.005, 0.01, 600, 60)]
    assert lim.method == Method(1.0, 0.02, 0.005) and lim.regulariser == 0.01
    # each check: the continuation only, warm but across the longer horizon (its multipliers end at 1 s)
    for st in lim.stages[1:5]:
        want = ["continuation"] if st.knob == "horizon" else ["continuation, warm"]
        assert [a[0] for sv in st.rays[0].solves for a in sv["attempts"]] == want, st.knob
    # the doubled effort reaches IPOPT: the last stage solved on a problem built with it (here, no executor)
    assert {"max_iter": 600, "max_resto_iter": 60} in [p._ipopt for p in limit._PROBLEMS.values()]
    # each stage's change against the stage whose rays it starts from (here the first: every check held)
    st = lim.stages
    for a, b in [(a, st[0]) for a in st[1:]]:
        assert a.change_deg == abs(a.rays[0].radius_deg - b.rays[0].radius_deg)
    assert lim.converged == all(s.change_deg <= 2.0 for s in lim.stages[1:])
    for st in lim.stages:  # each stage's radius is a verified recovery under that stage's method
        rec = st.rays[0].recovery
        assert st.rays[0].radius_deg == pytest.approx(4.0, abs=1e-6) and rec.feasible and not replay.violations(rec.margins)
        assert rec.t[-1] == pytest.approx(st.method.horizon) and len(rec.torques) == st.method.intervals


def _fake_rays(calls, radius):
    """A stand-in for ray_limits whose radius is ``radius(method, effort)`` (or ``radius(method,
    effort, regulariser)``): the stage logic of converged_limit without IPOPT."""
    import inspect

    def fake(model, cfg, dirs, executor, kw, progress, seeds, symmetric, same_method, resolution, **ray_kw):
        calls.append((kw["method"], dict(kw["ipopt"])))
        args = (kw["method"], kw["ipopt"], ray_kw["regulariser"])
        r = radius(*args[:len(inspect.signature(radius).parameters)])
        return [RayLimit(float(a), r, r + resolution, resolution) for a in dirs]
    return fake


def test_a_knob_that_moves_is_halved_again_until_it_does_not(monkeypatch):
    """The control interval moves the radius 1.0, then 0.5, then 0.25 deg per halving (the
    horizon and the step not at all): each interval that moved the radii is searched there (every
    start) before its own halving is checked; with two halvings allowed the study says not
    converged; with three the 2.5 ms check confirms the 5 ms interval, which is kept and every
    later knob checked there."""
    calls = []
    monkeypatch.setattr(limit, "ray_limits", _fake_rays(calls, lambda m, e: 10.0 - 100.0 * m.control_interval))
    two = converged_limit(None, None, [0.0, 90.0], Method(), resolution=0.25, halvings=2)
    assert [(s.knob, s.check, s.method.control_interval, s.change_deg) for s in two.stages[2:6]] == \
        [("control interval", True, 0.01, 1.0), ("control interval", False, 0.01, 0.0),
         ("control interval", True, 0.005, 0.5), ("control interval", False, 0.005, 0.0)]
    assert two.horizon_converged and not two.converged and two.method == Method(1.0, 0.005, 0.005)
    three = converged_limit(None, None, [0.0, 90.0], Method(), resolution=0.25, halvings=3)
    assert [(s.knob, s.check, s.method.control_interval, s.method.step, s.change_deg) for s in three.stages[2:]] == \
        [("control interval", True, 0.01, 0.005, 1.0), ("control interval", False, 0.01, 0.005, 0.0),
         ("control interval", True, 0.005, 0.005, 0.5), ("control interval", False, 0.005, 0.005, 0.0),
         ("control interval", True, 0.0025, 0.005, 0.25), ("step", True, 0.005, 0.0025, 0.0), ("regulariser", True, 0.005, 0.005, 0.0),
         ("IPOPT effort", False, 0.005, 0.005, 0.0)]
    assert three.converged and three.method == Method(1.0, 0.005, 0.005)
    assert [r.radius_deg for r in three.rays] == [9.5, 9.5]
    # knobs that move nothing: each checked once, the first stage's setting kept, nothing searched again
    monkeypatch.setattr(limit, "ray_limits", _fake_rays(calls, lambda m, e: 10.0))
    still = converged_limit(None, None, [0.0], Method(), resolution=0.25)
    assert [(s.knob, s.check, s.method) for s in still.stages] == \
        [("horizon", False, Method(1.0, 0.02, 0.005)), ("horizon", True, Method(1.5, 0.02, 0.005)),
         ("control interval", True, Method(1.0, 0.01, 0.005)), ("step", True, Method(1.0, 0.02, 0.0025)),
         ("regulariser", True, Method(1.0, 0.02, 0.005)), ("IPOPT effort", False, Method(1.0, 0.02, 0.005))]
    assert still.converged and still.method == Method(1.0, 0.02, 0.005)
    # a horizon that moves the radii (0.5 deg per step of T) is searched there; at 3 s it holds (0.1): 2 s kept
    monkeypatch.setattr(limit, "ray_limits", _fake_rays(calls, lambda m, e: 10.0 + {1.0: 0, 1.5: 0.5, 2.0: 1.0}.get(
        m.horizon, 1.1)))
    grown = converged_limit(None, None, [0.0], Method(), resolution=0.25)
    assert [(s.knob, s.check, s.method.horizon, round(s.change_deg, 9)) for s in grown.stages[1:6]] == \
        [("horizon", True, 1.5, 0.5), ("horizon", False, 1.5, 0.0), ("horizon", True, 2.0, 0.5),
         ("horizon", False, 2.0, 0.0), ("horizon", True, 3.0, 0.1)]
    assert grown.horizon_converged and grown.method == Method(2.0, 0.02, 0.005) and grown.rays[0].radius_deg == 11.0


def test_the_regulariser_is_checked_halved_and_the_radii_stay_at_it(monkeypatch):
    """The farthest start's regulariser c biases every maximum by k c deg: halved from 0.01, the
    check moves the radius by k x 0.005 deg, 0.2 at k = 40 (held: converged, the radii reported
    at c = 0.01, the step stage's), 0.4 at k = 80 (not converged); the check solves each ray's
    continuation only."""
    for k, ok in ((40.0, True), (80.0, False)):
        calls, kinds = [], []
        fake = _fake_rays(calls, lambda m, e, c: 10.0 - k * c)

        def spy(*a, **kw):
            kinds.append(kw.get("check", False))
            return fake(*a, **kw)

        monkeypatch.setattr(limit, "ray_limits", spy)
        lim = converged_limit(None, None, [0.0], Method(), resolution=0.25)
        assert [(s.knob, s.regulariser, round(s.change_deg, 9)) for s in lim.stages[-2:]] == \
            [("regulariser", 0.005, k * 0.005), ("IPOPT effort", 0.01, 0.0)]
        assert kinds == [s.check for s in lim.stages] and lim.stages[-2].check and not lim.stages[-1].check
        assert lim.converged is ok and lim.regulariser == 0.01 and lim.rays[0].radius_deg == pytest.approx(10.0 - k * 0.01)


def test_a_check_whose_continuation_fails_solves_the_other_starts(monkeypatch):
    """A knob's check (ray_limit(check=True)) solves the seed's continuation alone; only if that
    does not come within the resolution of the seed's radius are the neighbours solved, and the
    cold starts only if they do not either (a failed start says little by itself); the farthest
    is kept."""
    from modelgen.design.recovery import Recovery

    calls = []

    def fake_search(problem, direction_deg, starts, r_max, skip=None, regulariser=0.01):
        calls.append([k for k, _, _ in starts])
        ok = not set(calls[-1]) & failing
        rec = Recovery(np.zeros(6), ok, "Solve_Succeeded" if ok else "Maximum_Iterations_Exceeded", 1, np.zeros(1),
                       np.zeros((1, 6)), np.zeros((1, 2)), r_deg=6.5 if ok else float("nan"))
        rec.attempts = [(k, rec.status, 1, rec.r_deg if ok else float("nan"), f"{k}{i}", [(k, rec.status, 1)])
                        for i, k in enumerate(calls[-1])]
        return rec

    monkeypatch.setattr(limit.farthest, "search", fake_search)
    seed_rec = Recovery(np.zeros(6), True, "Solve_Succeeded", 1, np.zeros(1), np.zeros((1, 6)), np.zeros((1, 2)), r_deg=6.5)
    seed = RayLimit(45.0, 6.5, 6.5, 0.25, [], seed_rec)
    nb = RayLimit(22.5, 7.3, 7.3, 0.25, [], seed_rec)
    for failing, want in (({"x"}, [["continuation"]]),
                          ({"continuation"}, [["continuation"], ["neighbour"]]),
                          ({"continuation", "neighbour"}, [["continuation"], ["neighbour"], ["straight", "lqr"]])):
        calls.clear()
        ray = ray_limit(None, 45.0, seed=seed, neighbours=[nb], check=True)
        assert calls == want and ray.radius_deg == 6.5
        assert [sv["attempts"][0][0] for sv in ray.solves] == [k for c in want for k in c]
    # a search (not a check) goes from the warm starts to the cold ones directly, as before
    calls.clear()
    failing = {"continuation", "neighbour"}
    ray_limit(None, 45.0, seed=seed, neighbours=[nb])
    assert calls == [["continuation", "neighbour"], ["straight", "lqr"]]


def test_a_study_resumed_from_its_stages_runs_only_the_rest(monkeypatch):
    """Resumed from its first three stages, converged_limit runs the other stages only and
    reports what the uninterrupted study reports; a stage that is not the one it would run next
    is refused, naming both."""
    calls = []
    monkeypatch.setattr(limit, "ray_limits", _fake_rays(calls, lambda m, e: 8.0 + m.horizon - 50 * m.step))
    whole = converged_limit(None, None, [45.0], Method(), resolution=0.25)
    n = len(calls)
    calls.clear()
    again = converged_limit(None, None, [45.0], Method(), resolution=0.25, resume=whole.stages[:3])
    assert len(calls) == n - 3 and calls[0][0] == whole.stages[3].method
    assert [(s.knob, s.method, s.change_deg, s.rays[0].radius_deg) for s in again.stages] == \
        [(s.knob, s.method, s.change_deg, s.rays[0].radius_deg) for s in whole.stages]
    assert (again.converged, again.method) == (whole.converged, whole.method)
    with pytest.raises(InputError, match="resumed stage 2 is the horizon search at horizon 1 s.*not the horizon "
                                         "check at horizon 1.5 s"):
        converged_limit(None, None, [45.0], Method(), resolution=0.25, resume=[whole.stages[0], whole.stages[0]])
    # a check is not the search at the same setting
    k = [s.knob for s in whole.stages].index("control interval")
    assert whole.stages[k].check
    other = whole.stages[:k] + [dataclasses.replace(whole.stages[k], check=False)]
    with pytest.raises(InputError, match=f"resumed stage {k + 1} is the control interval search .* not the control "
                                         "interval check"):
        converged_limit(None, None, [45.0], Method(), resolution=0.25, resume=other)


@pytest.mark.slow
def test_the_compiled_nlp_is_cached_by_its_definition(tmp_path, monkeypatch):
    """The NLP's C is compiled once per definition into the compile cache and shared by every
    problem (and process) with that definition, whatever IPOPT's options; another definition
    gets a library of its own."""
    import shutil as sh
    if sh.which("gcc") is None:
        pytest.skip("no gcc: the problem runs interpreted")
    monkeypatch.setenv("MODELGEN_CACHE", str(tmp_path / "cache"))
    libs = lambda: sorted(p.name for p in (tmp_path / "cache").glob("recovery_*.so"))
    model, cfg = models.get("minitaur"), builtin("minitaur")
    a = RecoveryProblem(model, cfg, Method(horizon=0.5))
    x0 = a.initial_state(2.0, 45.0)
    ra = a.solve_from(x0, *a.guess(x0, "straight"))
    assert ra.feasible and len(libs()) == 1
    b = RecoveryProblem(model, cfg, Method(horizon=0.5), ipopt={"max_iter": 600, "max_resto_iter": 60})
    rb = b.solve_from(x0, *b.guess(x0, "straight"))
    assert len(libs()) == 1 and rb.iterations == ra.iterations and np.array_equal(rb.x, ra.x)
    c = RecoveryProblem(model, cfg, Method(horizon=0.5), admissible=CONSERVATIVE)
    c.solve_from(x0, *c.guess(x0, "straight"))
    assert len(libs()) == 2


@pytest.mark.slow
def test_a_compiled_solve_leaves_the_working_directory_as_it_was(tmp_path, monkeypatch):
    """CasADi writes the NLP's generated C into the working directory; 45 such files (5 million
    lines) once ended up committed. The problem generates it in a directory of its own."""
    import shutil as sh
    if sh.which("gcc") is None:
        pytest.skip("no gcc: the problem runs interpreted")
    monkeypatch.chdir(tmp_path)
    pb = RecoveryProblem(models.get("minitaur"), builtin("minitaur"))
    assert pb.compiled and pb.solve(pb.initial_state(2.0, 90.0)).feasible
    assert list(tmp_path.iterdir()) == []


# --- the shipped limit (examples/minitaur.recoverable.json), the designs' reference --------------
import json  # noqa: E402

from modelgen.studies import StudyOptions  # noqa: E402
from modelgen.studies import designs, physical_limit  # noqa: E402
from modelgen.symbolic.model import model_hash  # noqa: E402


@pytest.fixture(scope="module")
def shipped():
    return json.loads(physical_limit.shipped_limit_path(models.get("minitaur")).read_text())


def test_the_shipped_limit_is_this_config_models_and_settings(shipped, tmp_path):
    model, cfg = models.get("minitaur"), builtin("minitaur")
    assert (shipped["config_sha256"], shipped["model_sha256"]) == (cfg.digest, model_hash(model))
    want = json.loads(json.dumps(physical_limit.settings(StudyOptions())))
    assert {k: v for k, v in shipped["settings"].items() if k != "sets"} == {k: v for k, v in want.items() if k != "sets"}
    rec = physical_limit.limit_record(model, cfg, StudyOptions(), tmp_path)
    assert rec["source"] == "the shipped minitaur.recoverable.json" and rec["converged"]
    assert rec["radius_min_deg"] == shipped["sets"]["conservative"]["radius_min_deg"]


def test_a_limit_written_for_another_config_is_not_used(shipped, tmp_path, monkeypatch):
    model, cfg = models.get("minitaur"), builtin("minitaur")
    other = dict(shipped, config_sha256="0" * 16)
    (tmp_path / "recoverable.json").write_text(json.dumps(other))
    # out's file is for another config: the shipped one is used
    assert physical_limit.limit_record(model, cfg, StudyOptions(), tmp_path)["source"].startswith("the shipped")
    monkeypatch.setattr(physical_limit, "shipped_limit_path", lambda m: tmp_path / "recoverable.json")

    def computed(*a, **k):
        raise RuntimeError("computed here")
    monkeypatch.setattr(physical_limit, "study_recoverable", computed)
    with pytest.raises(RuntimeError, match="computed here"):   # neither matches: the study runs
        physical_limit.limit_record(model, cfg, StudyOptions(), tmp_path)
    (tmp_path / "recoverable.json").write_text(json.dumps(dict(shipped, settings={**shipped["settings"], "mu": 0.6})))
    with pytest.raises(RuntimeError, match="computed here"):   # other settings: not this limit
        physical_limit.limit_record(model, cfg, StudyOptions(), tmp_path)


# Both sets ship; where each converged (its last stage's horizon, interval and step), as its table says
SHIPPED_SETS = {"conservative": (CONSERVATIVE, (1.5, 0.01, 0.005)), "permissive": (PERMISSIVE, (2.0, 0.02, 0.005))}
# ... and the paper's true plant's conservative limit (examples/minitaur_paper_plant.toml), at its own setting
PAPER_PLANT_SETTING = (1.5, 0.02, 0.005)
SHIPPED_LIMITS = {("minitaur", "conservative"): SHIPPED_SETS["conservative"],
                  ("minitaur", "permissive"): SHIPPED_SETS["permissive"],
                  ("paper_plant", "conservative"): (CONSERVATIVE, PAPER_PLANT_SETTING)}


@functools.cache
def shipped_limit(which):
    """(config, shipped result): the built-in's, or the paper's true plant's."""
    model = models.get("minitaur")
    if which == "minitaur":
        return builtin("minitaur"), json.loads(physical_limit.shipped_limit_path(model).read_text())
    path = physical_limit.paper_plant_path(model)
    return load(model, read_text(path), str(path)), json.loads(path.with_suffix(".recoverable.json").read_text())


def test_the_shipped_limit_has_both_sets(shipped):
    assert set(shipped["sets"]) == set(SHIPPED_SETS) == set(shipped["settings"]["sets"])
    assert all(shipped["sets"][k]["admissible_set"].startswith(k + ":") for k in SHIPPED_SETS)


@pytest.mark.parametrize("which,name", SHIPPED_LIMITS)
def test_the_shipped_convergence_table_meets_its_own_criterion(which, name):
    """Recomputed from the table's radii: each stage's change, which knobs held, the radius
    reported (the last stage's, worst direction), and per direction the largest verified of at
    least three starts at the last setting, each a local maximum or the search's r_max (section 3)."""
    _, shipped = shipped_limit(which)
    st, res = shipped["sets"][name], shipped["settings"]["resolution_deg"]
    table = st["convergence"]
    held_row = lambda t: t["max_change_deg"] is not None and t["max_change_deg"] <= res + 1e-9
    setting = lambda t: (t["horizon_s"], t["control_interval_s"], t["step_s"])
    a, last = table[0], {}
    for b in table[1:]:
        # against the stage whose rays it starts from (radii and changes written to 1e-4 deg)
        assert b["max_change_deg"] == pytest.approx(max(abs(x - y) for x, y in zip(a["radius_deg"], b["radius_deg"])),
                                                    abs=1.5e-4)
        assert b["radius_min_deg"] == min(b["radius_deg"])
        if b["role"] == "check":
            last[b["knob"]] = b
        # a search and the effort's stage replace the rays; a check only where it moved them (its
        # horizon, interval or step the setting now: searched next, at that setting); the regulariser's never
        if b["knob"] == "IPOPT effort":   # at the setting kept
            assert setting(b) == setting(a)
            a = b
        elif b["role"] == "search" or (b["knob"] in ("horizon", "control interval", "step") and not held_row(b)):
            if b["role"] == "search":   # at the setting of the check before it, which moved the radii
                assert setting(b) == setting(a) and a["role"] == "check" and not held_row(a)
            a = b
    last["IPOPT effort"] = table[-1]
    assert table[0]["role"] == "search" and table[-1]["role"] == "search"
    held = {k: held_row(t) for k, t in last.items()}
    assert set(held) == {"horizon", "control interval", "step", "regulariser", "IPOPT effort"}
    assert last["regulariser"]["regulariser"] == st["regulariser"] / 2
    # the regulariser lowers a radius by at most c x the largest effort, 2 x the horizon; halving
    # it moved them far less (measured 0.0002, 0.0007 and 0.0044 deg against 0.03 and 0.04)
    assert st["regulariser_bias_bound_deg"] == pytest.approx(st["regulariser"] * 2 * table[-1]["horizon_s"])
    assert last["regulariser"]["max_change_deg"] <= st["regulariser_bias_bound_deg"] < res
    assert st["converged"] == all(held.values()) is True
    final = table[-1]
    assert (final["horizon_s"], final["control_interval_s"], final["step_s"]) == SHIPPED_LIMITS[which, name][1]
    radii = [c["radius_deg"] for c in st["cases"]]
    assert radii == final["radius_deg"] and st["radius_min_deg"] == min(radii)
    assert st["cases"][radii.index(min(radii))]["direction_deg"] == st["worst_direction_deg"]
    for c in st["cases"]:
        if c["first_failure_deg"] is None:
            assert c["radius_deg"] == pytest.approx(45.0, abs=1e-6)   # the search's r_max
        else:   # the farthest search's local maximum
            assert c["first_failure_deg"] == pytest.approx(c["radius_deg"], abs=1e-4)
        if c["mirror_of_deg"] is None:   # the largest verified of at least three starts at the last setting
            solved = [s for s in c["solves"] if s["attempts"][0][2] > 0]
            assert len(solved) >= 3, c["direction_deg"]
            assert c["radius_deg"] == round(max(s["r_deg"] for s in c["solves"] if s["feasible"]), 4)


@pytest.mark.parametrize("which,name", SHIPPED_LIMITS)
def test_the_shipped_limits_recovery_keeps_every_constraint_on_its_replay(which, name):
    """The worst direction's recovery, without IPOPT: from the reported error, every constraint at
    every node (recomputed here) and between them on scipy's adaptive replay, into the LQR's
    certified set; its mirror image the same along the mirrored direction. Its nodes are the true
    dynamics' to RK4's error at the 5 ms step (7.8e-6 conservative, 2.2e-5 the paper's plant,
    2.5e-4 permissive, whose recovery swings the body 128 deg; 1e-3 here, 4x the largest), far
    inside the replay's tolerance; the check has power: the torques scaled by 0.999 miss the nodes
    by 1.8e-3, 3.4e-3 and 3.6e-3."""
    model, (cfg, shipped) = models.get("minitaur"), shipped_limit(which)
    st = shipped["sets"][name]
    record, final = st["worst_recovery"], st["convergence"][-1]
    method = Method(final["horizon_s"], final["control_interval_s"], final["step_s"])
    assert method.text() == st["method"] == record["method"]
    pb = RecoveryProblem(model, cfg, method, dataclasses.replace(SHIPPED_LIMITS[which, name][0],
                                                                 mu=shipped["settings"]["mu"]))
    assert record["direction_deg"] == st["worst_direction_deg"] and round(record["radius_deg"], 4) == st["radius_min_deg"]
    rec = physical_limit.recovery_from_record(pb, record)
    np.testing.assert_allclose(rec.x0, pb.initial_state(record["radius_deg"], record["direction_deg"]), atol=1e-12)
    np.testing.assert_allclose(rec.x[0], rec.x0, rtol=0, atol=1e-12)   # the NLP's equality, to IPOPT's tolerance
    node_checks(pb, rec)
    m = replay.margins(pb, rec)
    assert not replay.violations(m) and m["defect"] <= 1e-3, m
    mir = mirrored(pb, rec)
    assert mir.feasible, mir.status
    np.testing.assert_allclose(mir.x0, pb.initial_state(record["radius_deg"], (record["direction_deg"] + 180) % 360),
                               atol=1e-12)
    weak = physical_limit.recovery_from_record(pb, {**record, "tau1": [0.999 * v for v in record["tau1"]],
                                                    "tau2": [0.999 * v for v in record["tau2"]]})
    assert replay.margins(pb, weak)["defect"] > 1e-3


def test_the_paper_plant_is_the_default_config_with_the_conditions_mass():
    """examples/minitaur_paper_plant.toml is the built-in config (examples/minitaur.toml) with the
    mass the paper's conditions give the true plant, every other key and value the same."""
    model, cfg = models.get("minitaur"), builtin("minitaur")
    true, data = shipped_limit("paper_plant")
    assert true.parameters == {**cfg.parameters, **Conditions().plant(cfg)} != cfg.parameters
    assert true.parameters["m"] == cfg.parameters["m"] * (1 + Conditions().mass_error)
    a, b = tomllib.loads(cfg.text), tomllib.loads(true.text)
    assert a["parameters"].pop("m") != b["parameters"].pop("m") and a == b   # every other key and value
    assert (data["config_sha256"], data["model_sha256"]) == (true.digest, model_hash(model))


def test_the_true_plants_limit_is_read_only_for_the_builtin_config_and_the_conditions_plant():
    """What designs reads as the paper's true plant's limit: the shipped result, for the built-in
    config with the conditions' mass at these settings, else nothing (it is not computed there)."""
    model, cfg = models.get("minitaur"), builtin("minitaur")
    plant, opts = Conditions().plant(cfg), StudyOptions()
    rec = physical_limit.paper_plant_limit(model, cfg, plant, opts)
    _, data = shipped_limit("paper_plant")
    assert rec["source"] == "the shipped minitaur_paper_plant.recoverable.json" and rec["converged"]
    assert rec["radius_min_deg"] == data["sets"]["conservative"]["radius_min_deg"]
    assert physical_limit.paper_plant_limit(model, cfg, {"m": 1.1 * cfg.parameters["m"]}, opts) is None
    other = load(model, cfg.text + "\n# another design\n", "other.toml")
    assert physical_limit.paper_plant_limit(model, other, plant, opts) is None
    assert physical_limit.paper_plant_limit(model, cfg, plant, StudyOptions(grid=3)) is None   # other settings
    line = designs.true_limit_md(model, rec)   # the designs page's line
    assert f"{rec['radius_min_deg']:.2f} deg worst direction" in line and "converged in every knob" in line
    assert "not shipped" in designs.true_limit_md(model, None)
    # 5 % more mass on the same motors: the worst direction recovers from less (measured 6.17 against 6.50)
    nominal = shipped_limit("minitaur")[1]["sets"]["conservative"]
    assert rec["radius_min_deg"] < nominal["radius_min_deg"] - 0.25


@pytest.mark.parametrize("text", ["{not json", "[1, 2]", '{"config_sha256": "%s", "model_sha256": "%s", "settings": 3}',
                                  '{"config_sha256": "%s", "model_sha256": "%s", "settings": %s, "sets": {"conservative": {}}}'])
def test_a_damaged_limit_result_is_refused_in_one_line(tmp_path, text):
    """Bad input: what is wrong and where, in one line, the file left as it was (a result for
    another config is not damaged: it is passed over, as tested above)."""
    model, cfg = models.get("minitaur"), builtin("minitaur")
    want = json.dumps(physical_limit.settings(StudyOptions()))
    text = text % ((cfg.digest, model_hash(model), want)[:text.count("%s")])
    f = tmp_path / "recoverable.json"
    f.write_text(text)
    with pytest.raises(InputError, match=r"recoverable.json: not a result of the recoverable study") as e:
        physical_limit.limit_record(model, cfg, StudyOptions(), tmp_path)
    assert "\n" not in str(e.value) and f.read_text() == text


@pytest.mark.parametrize("damage", ["manifest", "stage"])
def test_a_damaged_saved_stage_is_refused_in_one_line(tmp_path, damage):
    """A report directory's saved stages cut short (a full disk, a killed copy): the study says
    which file, in one line, and leaves it as it is, instead of a traceback or a silent restart."""
    key = {"config_sha256": "c", "settings": {"resolution_deg": 0.25}}
    store = physical_limit.StageStore(tmp_path, key)
    store.save(("conservative",), {"rays": [1.0, 2.0]})
    assert physical_limit.StageStore(tmp_path, key).load(("conservative",)) == [{"rays": [1.0, 2.0]}]
    f = tmp_path / physical_limit.STAGES_DIR / ("manifest.json" if damage == "manifest" else "conservative-1.pkl")
    f.write_bytes(f.read_bytes()[:-3])
    before = f.read_bytes()
    with pytest.raises(InputError, match=r"a damaged saved stage of the recoverable study") as e:
        physical_limit.StageStore(tmp_path, key).load(("conservative",))
    assert str(f) in str(e.value) and "\n" not in str(e.value) and f.read_bytes() == before
