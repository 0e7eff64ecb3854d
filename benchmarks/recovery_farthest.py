"""The physical limit's search (issue 23, section 4): the farthest start (the error maximised,
studies.limit.ray_limit) against the bisection it replaced (the fixed-start problem solved at
each error, up in steps of 2 deg then bisection to 0.25 deg, at least three starts before an
error counts as not recoverable), both in this script, on the same problem.

Conservative set, the study's first stage (1 s, 20 ms, 5 ms), the given directions: the radius
of each (the bisection's bracket must hold the farthest one), the IPOPT starts and the time.

Run: .venv/bin/python benchmarks/recovery_farthest.py [direction ...]   (default 45 90: ~6 min on one core)
"""
import sys
import time

from modelgen.config import builtin
from modelgen.design import farthest
from modelgen.design.recovery import CONSERVATIVE, Method, RecoveryProblem
from modelgen.studies.limit import ray_limit
from modelgen.symbolic import models


def bisection(problem, direction, r_start=2.0, r_max=45.0, resolution=0.25):
    """The search before: (radius, first failure, starts solved)."""
    lo, hi, best, starts = 0.0, float("inf"), None, 0

    def attempt(r):
        nonlocal starts
        rec = problem.solve(problem.initial_state(r, direction), best)
        starts += len(rec.attempts)
        return rec

    r = r_start
    while r <= r_max + 1e-9:
        rec = attempt(r)
        if not rec.feasible:
            hi = r
            break
        lo, best, r = r, rec, r + r_start
    while hi - lo > resolution + 1e-9 and hi < float("inf"):
        mid = (lo + hi) / 2
        rec = attempt(mid)
        if rec.feasible:
            lo, best = mid, rec
        else:
            hi = mid
    return lo, hi, starts


def main(directions):
    problem = RecoveryProblem(models.get("minitaur"), builtin("minitaur"), Method(1.0, 0.02, 0.005),
                              admissible=CONSERVATIVE)
    problem.initial_state(2.0, 0.0)
    problem._nlpsol(), farthest.nlp(problem)   # both compiled before the clocks start
    print(f"{'direction':>9} | {'bisection bracket (deg)':>23} | {'starts':>6} | {'s':>6} | "
          f"{'farthest (deg)':>14} | {'starts':>6} | {'s':>5} | ratio")
    total_b = total_f = 0.0
    for d in directions:
        t0 = time.perf_counter()
        lo, hi, nb = bisection(problem, d)
        tb = time.perf_counter() - t0
        t0 = time.perf_counter()
        ray = ray_limit(problem, d)
        tf = time.perf_counter() - t0
        total_b, total_f = total_b + tb, total_f + tf
        inside = lo - 1e-9 <= ray.radius_deg <= hi + 1e-9
        print(f"{d:9g} | {lo:10.2f} - {hi:<10.2f} | {nb:6d} | {tb:6.1f} | {ray.radius_deg:14.4f} | "
              f"{len(ray.solves):6d} | {tf:5.1f} | {tb / tf:.1f}x{'' if inside else '  (outside the bracket)'}")
    print(f"all: bisection {total_b:.0f} s, farthest {total_f:.0f} s: {total_b / total_f:.1f}x")


if __name__ == "__main__":
    main([float(a) for a in sys.argv[1:]] or [45.0, 90.0])
