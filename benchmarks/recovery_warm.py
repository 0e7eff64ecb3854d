"""The physical limit's warm starts (issue 23, section 4): a stage's continuation from the
stage before solved cold (the primal guess only) and warm (its multipliers too, mapped by
design.warmstart; farthest.WARM_START), both in this script, on the same problems and guesses.

Conservative set at the study's converged horizon (2 s), two refinements the study makes: the
RK4 step halved (5 -> 2.5 ms at a 5 ms control interval) and the control interval halved (10 ->
5 ms at a 5 ms step); the source of each is the farthest recovery at the coarser setting (from
the straight line and the clamped LQR). Per direction and refinement: both maxima (they must
agree to IPOPT's tolerance), iterations, time and the ratio.

Run: .venv/bin/python benchmarks/recovery_warm.py [direction ...]   (default 45 90: ~4 min on one core)
"""
import sys
import time

from modelgen.config import builtin
from modelgen.design import farthest
from modelgen.design.recovery import CONSERVATIVE, Method, RecoveryProblem
from modelgen.studies.limit import ray_limit
from modelgen.symbolic import models


def problem(method):
    p = RecoveryProblem(models.get("minitaur"), builtin("minitaur"), method, admissible=CONSERVATIVE)
    farthest.nlp(p)   # compiled before the clocks start
    return p


def main(directions):
    pairs = [("step 5 -> 2.5 ms", Method(2.0, 0.005, 0.005), Method(2.0, 0.005, 0.0025)),
             ("interval 10 -> 5 ms", Method(2.0, 0.01, 0.005), Method(2.0, 0.005, 0.005))]
    print(f"{'direction':>9} | {'refinement':>19} | {'cold (deg)':>10} | {'it':>4} | {'s':>5} | "
          f"{'warm (deg)':>10} | {'it':>4} | {'s':>5} | ratio")
    total_c = total_w = 0.0
    for name, m_src, m_dst in pairs:
        src_p, dst_p = problem(m_src), problem(m_dst)
        for d in directions:
            src = ray_limit(src_p, d).recovery   # from the straight line and the clamped LQR
            xs, ts = dst_p.guess(dst_p.initial_state(src.r_deg, d), "continuation", src)
            t0 = time.perf_counter()
            cold = farthest.solve(dst_p, d, xs, ts, src.r_deg)
            tc = time.perf_counter() - t0
            t0 = time.perf_counter()
            warm = farthest.solve(dst_p, d, xs, ts, src.r_deg, duals=src.duals)
            tw = time.perf_counter() - t0
            total_c, total_w = total_c + tc, total_w + tw
            same = cold.feasible and warm.feasible and abs(cold.r_deg - warm.r_deg) < 1e-4
            print(f"{d:9g} | {name:>19} | {cold.r_deg:10.4f} | {cold.iterations:4d} | {tc:5.1f} | "
                  f"{warm.r_deg:10.4f} | {warm.iterations:4d} | {tw:5.1f} | {tc / tw:.1f}x"
                  f"{'' if same else '  (different maxima or a failure: ' + cold.status + ', ' + warm.status + ')'}")
    print(f"all: cold {total_c:.0f} s, warm {total_w:.0f} s: {total_c / total_w:.1f}x")


if __name__ == "__main__":
    main([float(a) for a in sys.argv[1:]] or [45.0, 90.0])
