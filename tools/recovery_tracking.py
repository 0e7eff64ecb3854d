"""Exploratory probe for issue 24 (not a study, not the flashed step): how far around one of the
physical limit's recoveries does time-varying LQR tracking catch the robot?

The recovery (design.recovery, conservative set) from r deg along a direction; its nominal at
the 1 kHz tick (each 5 ms node re-integrated by 1 ms RK4 under its held torques); design.tvlqr
along it in motor torques (the LQR's Q sampled at the tick, R mapped from the virtual inputs to
the motor torques at the equilibrium, the DARE's S at the end), then the default LQR's law
(clamped, as the recovery problem's `lqr_torques`). The plant is the recovery problem's own
model at 1 ms RK4 with ideal state and torques clamped to the motor limit. A run is caught if it
ends inside the LQR's certificate; "strict" also needs the toe's normal force >= 0 and the
friction cone (mu = 0.8) at every tick and the leg inside its reach.

Run: .venv/bin/python tools/recovery_tracking.py [r_deg direction_deg horizon_s [plan_mu plan_floor_N
plan_torque_Nm]]   (KNOT_MS=n: the table keeps every n-th tick; JOIN=1: a start joins the plan at its tick of least
cost-to-go; PROJECT=1: each torque projected into the friction cone; LQR_ONLY=1: the upright LQR
alone, the baseline; OFFSETS="...": the radii probed, deg from r; default 6 45 1.5 and the conservative set's own mu, floor and the motors' limit)
"""
import dataclasses
import os
import sys

import numpy as np

from modelgen.config import builtin
from modelgen.design.contact import ContactLimits
from modelgen.design.library import track, tracking
from modelgen.design.recovery import CONSERVATIVE, Method, RecoveryProblem
from modelgen.symbolic import models

DT = 1e-3
KNOT = int(os.environ.get("KNOT_MS", "1"))   # ticks between the stored knots of the table
JOIN = os.environ.get("JOIN") == "1"           # start at the nominal's tick of least cost-to-go
PROJECT = os.environ.get("PROJECT") == "1"     # each tick's torque projected into the friction cone
LQR_ONLY = os.environ.get("LQR_ONLY") == "1"   # no plan: the upright LQR from every start (the baseline)


def main(r, direction, horizon, plan_mu=CONSERVATIVE.mu, plan_floor=CONSERVATIVE.normal_floor, plan_torque=None):
    model, cfg = models.get("minitaur"), builtin("minitaur")
    lim = cfg.motor_torque_limit
    # the plan may keep margins (friction, normal force, torque) the tracking can spend
    plan_set = dataclasses.replace(CONSERVATIVE, mu=plan_mu, normal_floor=plan_floor)
    plan_cfg = dataclasses.replace(cfg, motor_torque_limit=plan_torque or lim)
    pb = RecoveryProblem(model, plan_cfg, Method(horizon=horizon), plan_set)
    judge = RecoveryProblem(model, cfg, Method(horizon=horizon), CONSERVATIVE)
    rec = None
    for rr in np.arange(2.0, r + 1e-9, 1.0):   # continuation along the ray, as the study
        rec = pb.solve(pb.initial_state(rr, direction), rec)
        assert rec.feasible, (rr, rec.attempts)
    full = tracking(pb, rec, DT)
    tr = full.stored(KNOT) if KNOT > 1 else full
    print(f"table: a knot every {KNOT} ms, float32: {tr.words()} words, {4 * tr.words() / 1024:.1f} kB")
    print(f"planned with mu {plan_mu:g}, normal force >= {plan_floor:g} N, |tau| <= {plan_torque or lim:g} N m; "
          f"run with mu {CONSERVATIVE.mu:g}, |tau| <= {lim:g} N m")
    print(f"nominal: {rec.x0[1]:.4f} rad gamma, {full.ticks} ticks; the TVLQR's |K| up to {np.abs(full.K).max():.1f}")
    contact = ContactLimits(mu=CONSERVATIVE.mu, margin=0.05, floor=2.0, torque=lim) if PROJECT else None

    def join(x0):
        """The tick to start tracking from: the nominal's least cost-to-go from x0 (LQR-trees'
        time-indexed funnels: a start nearer upright joins the plan later); 0 unless JOIN."""
        if not JOIN:
            return 0
        d = x0[None] - full.x[:full.ticks]
        return int(np.argmin(np.einsum("ki,kij,kj->k", d, full.S[:full.ticks], d)))

    rows = []
    offsets = [float(v) for v in os.environ.get("OFFSETS", "-1.5 -1 -0.5 0 0.5 1 1.5").split()]
    for dr in offsets:
        for dd in (-10.0, 0.0, 10.0):
            x0 = judge.initial_state(r + dr, direction + dd)
            k0 = join(x0)
            law = None if LQR_ONLY else dataclasses.replace(tr, x=tr.x[k0:], tau=tr.tau[k0:], K=tr.K[k0:], S=tr.S[k0:])
            run = track(judge, law, x0, horizon + 1.5, contact=contact)
            rows.append((r + dr, direction + dd, run.caught, run.strict))
            print(f"  {r + dr:5.2f} deg along {direction + dd:5.1f} (joins at {k0} ms): caught {run.caught!s:5}, "
                  f"strict {run.strict!s:5} (least normal force {run.least_normal_N:7.2f} N, least friction margin "
                  f"{run.least_friction_margin_N:7.2f} N)", flush=True)
    print(f"caught {sum(c for *_, c, _ in rows)} of {len(rows)}, strictly {sum(s for *_, s in rows)}")


if __name__ == "__main__":
    args = [float(a) for a in sys.argv[1:]] or [6.0, 45.0, 1.5]
    main(*args)
