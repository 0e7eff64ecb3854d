"""The recovery NLP's ground-force rows (issue 23, section 4): stop 40's NLP, which bounded the
toe's normal force and friction at the end of every RK4 step as well as at its start (inside a
control interval the end of a step is the next step's start under the same torque: the same row
twice), against the NLP without those duplicates (design.recovery), both in this script, on
the study's first stage: conservative set, 16 directions with the proven mirror (8 searched,
then the sweep), 1 s, 20 ms intervals, 5 ms steps, 2 worker processes, each NLP compiled before
the clocks start. Prints each arm's time, IPOPT iterations, the ratios and how far the radii
agree (the feasible sets are the same: the maxima must be too).

Run: .venv/bin/python benchmarks/recovery_rows.py   (~2 min on 2 cores)
"""
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from modelgen.config import builtin
from modelgen.design import farthest
from modelgen.design.recovery import CONSERVATIVE, IPOPT_EFFORT, Method, RecoveryProblem
from modelgen.studies import limit
from modelgen.symbolic import models


class WithDuplicates(RecoveryProblem):
    """Stop 40's NLP: the ground force also at every step's end inside an interval."""

    def _ocp(self, ca, nx, start):
        rows, X, T, made = super()._ocp(ca, nx, start)
        ad, s, N = self.admissible, self.substeps, self.intervals * self.substeps
        inner = [j for j in range(1, N + 1) if j % s]
        if inner:
            G = self.grf.map(len(inner))(X[:, inner], T[:, [(j - 1) // s for j in inner]])
            rows.add(G[1, :] >= ad.normal_floor, "normal@end inside", self.t[inner], density="step")
            rows.add(rows.opti.bounded(-ad.mu * G[1, :], G[0, :], ad.mu * G[1, :]), "friction@end inside",
                     self.t[inner], point_major=False, density="step")
        return rows, X, T, made


def main():
    model, cfg = models.get("minitaur"), builtin("minitaur")
    kw = {"admissible": CONSERVATIVE, "ipopt": dict(IPOPT_EFFORT), "method": Method(1.0, 0.02, 0.005)}
    dirs = [22.5 * k for k in range(16)]
    out = {}
    for name, cls in (("duplicated rows (stop 40)", WithDuplicates), ("once (stop 41)", RecoveryProblem)):
        limit.RecoveryProblem = cls   # problem_for builds this class (the workers fork after it)
        limit._PROBLEMS.clear()
        problem = limit.problem_for(model, cfg, kw)
        farthest.nlp(problem)   # compiled into the cache (each worker loads it)
        rows = problem._far[3]["g"].shape[0]
        with ProcessPoolExecutor(2) as ex:
            t0 = time.perf_counter()
            rays = limit.ray_limits(model, cfg, dirs, ex, kw, symmetric=True, r_start=2.0, r_max=45.0, resolution=0.25)
            dt = time.perf_counter() - t0
        its = sum(t[2] for r in rays if r.mirror_of is None for sv in r.solves for t in sv["attempts"])
        out[name] = (dt, its, np.array([r.radius_deg for r in rays]))
        print(f"{name:>26}: {rows} constraint rows, {dt:5.1f} s, {its} IPOPT iterations, worst "
              f"{out[name][2].min():.4f} deg", flush=True)
    limit.RecoveryProblem = RecoveryProblem
    (t_d, i_d, r_d), (t_o, i_o, r_o) = out.values()
    print(f"without the duplicates: {t_d / t_o:.2f}x the time, {i_d / i_o:.2f}x the iterations; radii agree to "
          f"{np.max(np.abs(r_d - r_o)):.1e} deg")


if __name__ == "__main__":
    main()
