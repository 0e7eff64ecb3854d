"""Exploratory probe for issue 24 (not a study, not the flashed step): how much of the error
space does a library of tracked recoveries (design.library) catch with strict contact, and what
would it cost in flash?

Entries: per searched direction (every 22.5 deg from 0 to 157.5; the other eight are their
proven mirror images, design.mirror) and plan radius (PLAN_RADII, deg), a recovery of the
conservative problem planned with margins (mu 0.6, 10 N, 3.0 N m), tracked by TVLQR at the 1 ms
tick; its funnel level from sampled starts around it (design.library.funnel_level, strict).
A start inside the LQR's certified set, or inside no funnel, runs the upright LQR; else the entry
whose funnel holds it most deeply. Every run: the problem's plant, ideal state, torques projected
onto the contact polygon (mu 0.8 - 0.05, 2 N, 3.5 N m), 3 s, judged strictly (ends in the LQR's
certified set, the toe's force in the cone and above zero throughout).

Run: .venv/bin/python tools/library_coverage.py   (PLAN_RADII="3 5" by default; KNOT_MS=10)
"""
import dataclasses
import os
import time

import numpy as np

from modelgen.config import builtin
from modelgen.design.contact import ContactLimits
from modelgen.design.library import Entry, funnel_level, select, track, tracking
from modelgen.design.mirror import mirrored, problem_mirror
from modelgen.design.recovery import CONSERVATIVE, Method, RecoveryProblem
from modelgen.symbolic import models

PLAN_RADII = [float(v) for v in os.environ.get("PLAN_RADII", "3 5").split()]
KNOT = int(os.environ.get("KNOT_MS", "10"))
T_RUN = 3.0
STEP = 0.25   # deg: the coverage scan along each direction


def main():
    t0 = time.time()
    model, cfg = models.get("minitaur"), builtin("minitaur")
    lim = cfg.motor_torque_limit
    plan = RecoveryProblem(model, dataclasses.replace(cfg, motor_torque_limit=3.0), Method(horizon=1.5),
                           dataclasses.replace(CONSERVATIVE, mu=0.6, normal_floor=10.0))
    judge = RecoveryProblem(model, cfg, Method(horizon=1.5), CONSERVATIVE)
    polygon = ContactLimits(0.8, 0.05, 2.0, lim)
    pm, why = problem_mirror(plan)
    assert pm is not None, why
    entries, words = [], 0
    for d in np.arange(0.0, 180.0, 22.5):
        prev = None
        for r in PLAN_RADII:
            rec = plan.solve(plan.initial_state(r, d), prev, kinds=("continuation", "straight", "lqr"))
            if not rec.feasible:
                print(f"  no plan from {r:g} deg along {d:g} ({rec.attempts})", flush=True)
                continue
            prev = rec
            for dd, rr in ((d, rec), (pm.direction(d), mirrored(plan, rec))):
                if not rr.feasible:
                    continue
                tr = tracking(plan, rr).stored(KNOT)
                starts = [judge.initial_state(r + a, dd + b) for a in (-1.5, -1.0, -0.5, 0.0, 0.5, 1.0)
                          for b in (-10.0, -5.0, 0.0, 5.0, 10.0)]
                rho = funnel_level(judge, tr, starts, T_RUN, polygon)
                entries.append(Entry(tr, rho, len(starts), (r, dd)))
                words += tr.words()
                print(f"  entry {r:g} deg along {dd:g}: rho {rho:.3g} ({time.time() - t0:.0f} s)", flush=True)
    print(f"{len(entries)} entries, {sum(e.rho > 0 for e in entries)} with a funnel; at {KNOT} ms knots in float32 "
          f"{4 * words / 1024:.0f} kB")

    def caught(x0, library=True):
        if judge.V(x0) <= judge.certificate.level or not library:
            return track(judge, None, x0, T_RUN, polygon).strict
        j = select(entries, x0)
        return track(judge, None if j is None else entries[j].tracking, x0, T_RUN, polygon).strict

    for library in (False, True):
        radii = []
        for d in np.arange(0.0, 360.0, 22.5):
            r = 0.0
            while r + STEP <= 8.0 + 1e-9 and caught(judge.initial_state(r + STEP, d), library):
                r += STEP
            radii.append(r)
        label = "library" if library else "LQR + polygon alone"
        print(f"{label}: worst {min(radii):.2f} deg; by direction {dict(zip(np.arange(0, 360, 22.5).tolist(), radii))}"
              f" ({time.time() - t0:.0f} s)", flush=True)


if __name__ == "__main__":
    main()
