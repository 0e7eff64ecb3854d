"""The physical limit's refinement (issue 23, section 4): a halved knob searched from every
start (stop 40: each ray's continuation and its two neighbours' recoveries) against checked
(stop 41, studies.limit: the continuation alone, the other starts only where it falls short of
the seed's radius by more than the resolution), both in this script, from the same seed rays,
on the same problems and the same 2 worker processes, the NLPs compiled before the clocks start.

Conservative set, 16 directions with the proven mirror (8 searched), 1 s horizon: the seed is the
study's first stage (20 ms intervals, 5 ms steps, searched); the refinements are the control
interval halved (10 ms) and the RK4 step halved (2.5 ms). Per refinement and arm: wall time,
IPOPT starts and iterations, the worst radius, and the largest difference of a direction's radius
between the arms (a check's radius is its continuation's maximum; a search's the farthest of its
starts: where they differ by more than the resolution, the check would have missed a maximum).

Run: .venv/bin/python benchmarks/recovery_refine.py   (~4 min on 2 cores)
"""
import time
from concurrent.futures import ProcessPoolExecutor

from modelgen.config import builtin
from modelgen.design import farthest
from modelgen.design.recovery import CONSERVATIVE, IPOPT_EFFORT, Method
from modelgen.studies.limit import problem_for, ray_limits
from modelgen.symbolic import models


def kw(method):
    return {"admissible": CONSERVATIVE, "ipopt": dict(IPOPT_EFFORT), "method": method}


def effort(rays):
    """(IPOPT starts, iterations) of the searched rays."""
    tries = [t for r in rays if r.mirror_of is None for sv in r.solves for t in sv["attempts"]]
    return len(tries), sum(t[2] for t in tries)


def main():
    model, cfg = models.get("minitaur"), builtin("minitaur")
    base = Method(1.0, 0.02, 0.005)
    refinements = [("interval 20 -> 10 ms", Method(1.0, 0.01, 0.005)), ("step 5 -> 2.5 ms", Method(1.0, 0.02, 0.0025))]
    for m in [base] + [m for _, m in refinements]:
        farthest.nlp(problem_for(model, cfg, kw(m)))   # compiled into the cache (each worker loads it)
    dirs = [22.5 * k for k in range(16)]
    common = {"symmetric": True, "r_start": 2.0, "r_max": 45.0, "resolution": 0.25}
    with ProcessPoolExecutor(2) as ex:
        seeds = ray_limits(model, cfg, dirs, ex, kw(base), **common)
        print(f"seed (1 s, 20 ms, 5 ms, searched): worst {min(r.radius_deg for r in seeds):.4f} deg", flush=True)
        total = {True: 0.0, False: 0.0}
        for name, m in refinements:
            out = {}
            for check in (False, True):
                t0 = time.perf_counter()
                rays = ray_limits(model, cfg, dirs, ex, kw(m), seeds=seeds, check=check, **common)
                out[check] = (time.perf_counter() - t0, rays)
                total[check] += out[check][0]
                starts, its = effort(rays)
                print(f"{name:>20} | {'checked' if check else 'searched':>8} | {out[check][0]:6.1f} s | {starts:3d} starts "
                      f"| {its:5d} iterations | worst {min(r.radius_deg for r in rays):.4f} deg", flush=True)
            diff = max(abs(a.radius_deg - b.radius_deg) for a, b in zip(out[True][1], out[False][1]))
            print(f"{name:>20} | searched against checked: {out[False][0] / out[True][0]:.2f}x; radii differ by at most "
                  f"{diff:.1e} deg (resolution 0.25)", flush=True)
    print(f"both refinements: searched {total[False]:.1f} s, checked {total[True]:.1f} s: "
          f"{total[False] / total[True]:.2f}x")


if __name__ == "__main__":
    main()
