"""IPOPT's linear solver on the recovery NLP (issue 23, section 4): MUMPS' fill-reducing orderings
and SPRAL against MUMPS' default, on the compiled conservative 1 s problem (the study's first
stage), from the straight-line start at 6.5 deg (fails: the iteration cap) and 6.25 deg (solves)
along 45 deg. Times per solve and the ratio against the default in this run; HSL's MA27 is tried
too (CasADi's build has no HSL library: it reports the option invalid).

Run: .venv/bin/python benchmarks/recovery_linear_solver.py   (~3 min on one core)
"""
import time

from modelgen.config import builtin
from modelgen.design.admissible import CONSERVATIVE, Method
from modelgen.design.recovery import IPOPT_EFFORT, RecoveryProblem
from modelgen.symbolic import models

CASES = ((6.5, 45.0), (6.25, 45.0))
VARIANTS = [("MUMPS, default ordering", {})] + \
    [(f"MUMPS, mumps_pivot_order {k}", {"mumps_pivot_order": k}) for k in (0, 2, 3, 4, 5, 6)] + \
    [("SPRAL", {"linear_solver": "spral"}), ("MA27 (HSL)", {"linear_solver": "ma27"})]


def main():
    model, cfg = models.get("minitaur"), builtin("minitaur")
    base = None
    for name, extra in VARIANTS:
        pb = RecoveryProblem(model, cfg, Method(1.0), CONSERVATIVE, ipopt={**IPOPT_EFFORT, **extra})
        warm = pb.initial_state(1.0, 0.0)
        pb.solve_from(warm, *pb.guess(warm, "straight"))   # compile and load outside the timing
        total, out = 0.0, []
        for r, a in CASES:
            x0 = pb.initial_state(r, a)
            t0 = time.perf_counter()
            rec = pb.solve_from(x0, *pb.guess(x0, "straight"))
            dt = time.perf_counter() - t0
            total += dt
            out.append(f"{r:g} deg: {rec.status}, {rec.iterations} it, {dt:.2f} s")
        base = base or total
        print(f"{name:28s} {total:6.2f} s ({total / base:.2f}x the default)  " + "; ".join(out), flush=True)


if __name__ == "__main__":
    main()
