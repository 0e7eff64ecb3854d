"""The physical limit's search levers (issue 23, section 4), each against its baseline in this script.

1. IPOPT's restoration cap (design.recovery.IPOPT_EFFORT, 30 successive restoration
   iterations per start) against IPOPT's default (no cap, 3,000,000): the rays along the given
   directions, conservative set, 1 s horizon, 0.25 deg; time per ray and the radii (must agree).
2. The mirror (design.mirror): the rays along 45 and 225 deg searched both, against 45 searched and
   225 mirrored; time and radii (must agree).

Run: .venv/bin/python benchmarks/recovery_levers.py [direction ...]   (default 45 90: ~10 min on one core)
"""
import sys
import time

from modelgen.config import builtin
from modelgen.studies.limit import problem_for, ray_limit, ray_limits
from modelgen.design.recovery import CONSERVATIVE, IPOPT_EFFORT, Method, RecoveryProblem
from modelgen.symbolic import models

KW = dict(r_start=2.0, resolution=0.25)


def timed(f):
    t0 = time.perf_counter()
    out = f()
    return out, time.perf_counter() - t0


def main(directions):
    model, cfg = models.get("minitaur"), builtin("minitaur")
    problems = {}
    for name, effort in (("capped", dict(IPOPT_EFFORT)), ("uncapped", {"max_iter": IPOPT_EFFORT["max_iter"]})):
        pb = problems[name] = RecoveryProblem(model, cfg, Method(horizon=1.0), CONSERVATIVE, ipopt=effort)
        pb.solve(pb.initial_state(1.0, 0.0))   # compile outside the timing
    total = {"capped": 0.0, "uncapped": 0.0}
    print("1. restoration cap: conservative rays at 1 s, 0.25 deg")
    for a in directions:
        rays = {}
        for name, pb in problems.items():
            rays[name], dt = timed(lambda: ray_limit(pb, a, **KW))
            total[name] += dt
            print(f"   {a:6.1f} deg {name:9s}: radius {rays[name].radius_deg:6.2f} deg, {dt:6.1f} s")
        assert rays["capped"].radius_deg == rays["uncapped"].radius_deg, "the cap moved a radius"
    print(f"   ratio uncapped / capped: {total['uncapped'] / total['capped']:.2f}x "
          f"({total['uncapped']:.0f} s / {total['capped']:.0f} s)")

    print("2. mirror: the rays along 45 and 225 deg")
    kw = {"admissible": CONSERVATIVE, "method": Method(horizon=1.0)}
    warm = problem_for(model, cfg, kw)
    warm.solve(warm.initial_state(1.0, 0.0))   # compile outside the timing
    both, t_both = timed(lambda: ray_limits(model, cfg, [45.0, 225.0], problem_kw=kw, symmetric=False, **KW))
    half, t_half = timed(lambda: ray_limits(model, cfg, [45.0, 225.0], problem_kw=kw, symmetric=True, **KW))
    assert [r.radius_deg for r in both] == [r.radius_deg for r in half], "the mirror moved a radius"
    print(f"   searched both {t_both:.1f} s, one mirrored {t_half:.1f} s: {t_both / t_half:.2f}x "
          f"(radii {[r.radius_deg for r in half]})")


if __name__ == "__main__":
    main([float(a) for a in sys.argv[1:]] or [45.0, 90.0])
