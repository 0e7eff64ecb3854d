"""The physical limit's search on more workers (issue 23, section 4): the study's first stage
(conservative set, 16 directions with the proven mirror, so 8 searched, then the sweep; 1 s,
20 ms, 5 ms) on 1 local worker process and on N, both in this script, the NLP compiled into the
cache before the clocks start. Prints each run's time, the ratio and whether the radii agree
(they must: every ray's starts are the same whichever process solves them).

The study's executor is the same for local processes and a Dask cluster (`--scheduler`); a
machine of 2 cores measures 1 against 2.

Run: .venv/bin/python benchmarks/recovery_workers.py [N]   (default 2: ~3 min on 2 cores)
"""
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

from modelgen.config import builtin
from modelgen.design import farthest
from modelgen.design.recovery import CONSERVATIVE, IPOPT_EFFORT, Method
from modelgen.studies.limit import problem_for, ray_limits
from modelgen.symbolic import models


def main(n):
    model, cfg = models.get("minitaur"), builtin("minitaur")
    kw = {"admissible": CONSERVATIVE, "ipopt": dict(IPOPT_EFFORT), "method": Method(1.0, 0.02, 0.005)}
    farthest.nlp(problem_for(model, cfg, kw))   # compiled into the cache (each worker loads it)
    dirs = [22.5 * k for k in range(16)]
    out = {}
    for workers in (1, n):
        with ProcessPoolExecutor(workers) as ex:
            t0 = time.perf_counter()
            rays = ray_limits(model, cfg, dirs, ex, kw, symmetric=True, r_start=2.0, r_max=45.0, resolution=0.25)
            out[workers] = (time.perf_counter() - t0, [r.radius_deg for r in rays])
        print(f"{workers} worker(s): {out[workers][0]:.1f} s", flush=True)
    same = max(abs(a - b) for a, b in zip(out[1][1], out[n][1]))
    print(f"{n} workers against 1: {out[1][0] / out[n][0]:.2f}x (cores: {os.cpu_count()}); "
          f"radii agree to {same:.1e} deg")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 2)
