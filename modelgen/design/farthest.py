"""The farthest start (issue 23, section 4): the recovery problem (design.recovery) with the
initial error r along a direction a decision of the NLP, maximised. A converged solve is a local
maximum of r: no error a little farther along the ray has a recovery near this one, which is more
than failed fixed-start solves say (a start stopped at IPOPT's cap says only that it stopped).
The physical limit's search (studies.limit) is made of these; the trajectory library plans with
the fixed-start problem.
"""
from __future__ import annotations

import logging
import time

import numpy as np

from modelgen.design.recovery import REPEATED, SUCCESS, Recovery, RecoveryProblem, start_key
from modelgen.design.warmstart import Duals, mapped

log = logging.getLogger(__name__)

# the farthest-start problem maximises r - regulariser x effort: the effort makes the torques of
# the maximum unique (without it IPOPT wandered: 227 iterations from a continuation at 1e-3
# against 89 at 1e-2) and biases r below its supremum; measured at 45 deg (2 s, 20 ms): the bias
# is 1.4e-3 deg at 1e-2, 9.5e-3 at 1e-1 (against 1e-3), far below the study's 0.25 deg. It is a
# parameter of the NLP (a knob the converged limit halves without compiling again)
FARTHEST_REGULARISER = 1e-2
# two farthest errors this close are the same maximum (IPOPT's tolerance; the first one found is kept,
# so a sweep does not chase round-off: two starts reached 6.2854 at 45 deg 4e-15 apart)
SAME_R_DEG = 1e-6
# a continuation from the ray's own recovery over at least this problem's horizon also takes its
# multipliers (design.warmstart) and starts IPOPT's barrier low: from the stage before at 45 deg
# (2 s) it took 33 iterations against 108 cold (interval halved to 10 ms), 25 against 68 (5 ms),
# 24 against 108 (step halved to 2.5 ms; 41 against 76 at 90 deg), to the same maximum within
# 3e-6 deg; mu_init 1e-4 saved less, tighter bound pushes were erratic (21-48). Across a longer
# horizon the multipliers past the source's end are unknown: warm, 163 iterations against 119
# cold (0 deg, 1 to 1.5 s), so those are cold. A neighbour's multipliers belong to another
# manoeuvre: warm, the conservative study's neighbour starts took 2731 and 2866 iterations in
# its two interval stages against 2015 and 1952 cold (four of them failed warm), so they are
# cold. A warm start that fails is solved cold.
WARM_START = {"warm_start_init_point": "yes", "mu_init": 1e-6}


def nlp(problem):
    """``problem``'s farthest-start NLP (compiled) and its bounds function, made once: the same
    decisions and constraints, the start x_eq + r d with the error r (deg) a decision along the
    direction d (a parameter), maximised (the effort regularises: the regulariser, a parameter,
    times it)."""
    import casadi as ca

    if problem._far is None:
        nx = len(problem.model.states)

        def along(rows, X):
            r, d = rows.opti.variable(), rows.opti.parameter(nx)
            rows.add(X[:, 0] == ca.DM(problem.x_eq) + r * d, "start", [0.0])
            return r, d

        rows, X, T, (r, d) = problem._ocp(ca, nx, along)
        opti = rows.opti
        r_max, c = opti.parameter(), opti.parameter()
        rows.add(opti.bounded(0.0, r, r_max), "r", [0.0])
        opti.minimize(-r + c * problem._effort(ca, T))
        made, bounds = problem._nlp_of(opti)
        problem._far = (problem._compile(made, "farthest"), bounds, tuple(rows.blocks), made)
    return problem._far


def solve(problem: RecoveryProblem, direction_deg: float, xs, ts, r_init: float, r_max: float = 45.0,
          duals=None, regulariser: float = FARTHEST_REGULARISER) -> Recovery:
    """One IPOPT solve of the farthest-start problem along ``direction_deg`` (the largest error
    r <= r_max from which the constraints can be met, and its recovery) from the guess
    (xs, ts) at r_init, verified by its adaptive replay. A converged solve is a local maximum
    of r: no error a little farther along the ray has a recovery near this one. ``duals``
    (warmstart.Duals of another solve): IPOPT warm-started from them (WARM_START)."""
    solver, bounds, blocks, made = nlp(problem)
    d = problem.initial_state(1.0, direction_deg) - np.asarray(problem.x_eq, float)   # per degree
    p = np.r_[d, r_max, regulariser]
    lbg, ubg = bounds(p)
    xs, ts = np.asarray(xs, float), np.asarray(ts, float)
    kw = {}
    if duals is not None:
        if problem._far_warm is None:
            problem._far_warm = problem._compile(made, "farthest", WARM_START)
        solver, kw["lam_g0"] = problem._far_warm, mapped(duals, blocks, problem.method)
    sol = solver(x0=np.r_[xs.ravel(), ts.ravel(), r_init], p=p, lbg=lbg, ubg=ubg, **kw)
    stats, w = solver.stats(), np.array(sol["x"]).ravel()
    status = str(stats.get("return_status", "unknown"))
    xs, ts, r = w[:xs.size].reshape(xs.shape), w[xs.size:xs.size + ts.size].reshape(ts.shape), float(w[-1])
    duals = Duals.of(blocks, sol, problem.method, problem.admissible)
    rec = Recovery(problem.initial_state(r, direction_deg), status in SUCCESS, status, int(stats.get("iter_count", -1)),
                   problem.t.copy(), xs, ts, problem.V(xs[-1]), r_deg=r, duals=duals)
    return problem.verify(rec)


def warm_from(problem: RecoveryProblem, kind: str, rec: Recovery | None):
    """``rec``'s multipliers if a start of ``kind`` from it is warm (WARM_START: a continuation
    over at least the problem's horizon, in the same admissible set: the permissive study's first
    stage continued the conservative recoveries warm and 7 of 8 stopped at IPOPT's cap, then
    solved cold in 60-138 iterations)."""
    if kind != "continuation" or rec is None or rec.duals is None or rec.t[-1] < problem.horizon - 1e-9 or \
            rec.duals.admissible != problem.admissible:
        return None
    return rec.duals


def search(problem: RecoveryProblem, direction_deg: float, starts, r_max: float = 45.0, skip: dict | None = None,
           regulariser: float = FARTHEST_REGULARISER) -> Recovery:
    """The farthest verified recovery along ``direction_deg`` over ``starts`` [(kind, r_init,
    recovery or None)], every one of them solved (kind: continuation, neighbour, straight,
    lqr, as ``guess``; the guess is made at r_init; warm where warm_from says so, and cold
    again if that fails): the one of largest r, every start's (kind, status, iterations, r,
    key, tries) in its ``attempts`` (key: start_key of the start; tries: [(how, status,
    iterations)] of its IPOPT runs, status and iterations the last's and their sum);
    infeasible only when every start failed; ``regulariser``: the effort's weight. ``skip``:
    {key: status} of starts solved before (IPOPT is deterministic): not solved again, recorded
    with that status and no iterations, as they are kept already."""
    attempts, best, last = [], None, None
    for kind, r_init, rec0 in starts:
        r_init = float(np.clip(r_init, 0.0, r_max))
        xs, ts = problem.guess(problem.initial_state(r_init, direction_deg), kind, rec0)
        key = start_key(np.r_[direction_deg, r_init, r_max, regulariser], xs, ts)
        if skip and key in skip:
            attempts.append((kind, skip[key], 0, float("nan"), key, [(kind, skip[key], 0)]))
            continue
        tries, duals = [], warm_from(problem, kind, rec0)
        for d in ([duals] if duals is not None else []) + [None]:
            t0 = time.perf_counter()
            rec = solve(problem, direction_deg, xs, ts, r_init, r_max, duals=d, regulariser=regulariser)
            how = kind if d is None else f"{kind}, warm"
            log.debug("%s along %g from %s at %.2f: %s, r %.4f after %d iterations, %.1f s", problem.method.text(),
                      direction_deg, how, r_init, rec.status, rec.r_deg, rec.iterations, time.perf_counter() - t0)
            tries.append((how, rec.status, rec.iterations))
            if rec.feasible:
                break
        attempts.append((kind, rec.status, sum(t[2] for t in tries), rec.r_deg if rec.feasible else float("nan"), key,
                         tries))
        last = rec
        if rec.feasible and (best is None or rec.r_deg > best.r_deg + SAME_R_DEG):
            best = rec
    out = best if best is not None else last
    if out is None:   # every start was solved before
        xs, ts = problem.guess(problem.x_eq, "straight")
        out = Recovery(np.asarray(problem.x_eq, float), False, REPEATED, 0, problem.t.copy(), xs, ts, problem.V(xs[-1]))
    out.attempts = attempts
    return out
