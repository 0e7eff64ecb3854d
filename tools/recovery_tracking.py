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
from modelgen.design.contact import ContactLimits, admissible_rows
from modelgen.design.contact import project as project_torques
from modelgen.design.lqr import c2d_lqr, dlqr
from modelgen.design.tvlqr import linearize_along, tvlqr
from modelgen.design.recovery import CONSERVATIVE, Method, RecoveryProblem
from modelgen.symbolic import models

DT = 1e-3
KNOT = int(os.environ.get("KNOT_MS", "1"))   # ticks between the stored knots of the table
JOIN = os.environ.get("JOIN") == "1"           # start at the nominal's tick of least cost-to-go
PROJECT = os.environ.get("PROJECT") == "1"     # each tick's torque projected into the friction cone
LQR_ONLY = os.environ.get("LQR_ONLY") == "1"   # no plan: the upright LQR from every start (the baseline)


def nominal(pb, rec, step):
    per = round(pb.method.step / DT)
    xs, us = [], []
    for j in range(len(rec.t) - 1):
        tq = rec.torques[j // pb.substeps]
        x = rec.x[j]
        for _ in range(per):
            xs.append(x)
            us.append(tq)
            x = np.array(step(x, tq)).ravel()
    xs.append(rec.x[-1])
    return np.array(xs), np.array(us)


def fit(M, knot):
    """M (ticks, ...) kept at every knot-th tick (and the last) in float32, linearly interpolated back."""
    M = np.asarray(M)
    idx = np.unique(np.r_[np.arange(0, len(M), knot), len(M) - 1])
    kept = M[idx].astype(np.float32).astype(float)
    flat = kept.reshape(len(idx), -1)
    out = np.array([np.interp(np.arange(len(M)), idx, flat[:, j]) for j in range(flat.shape[1])]).T
    return out.reshape(M.shape)


def main(r, direction, horizon, plan_mu=CONSERVATIVE.mu, plan_floor=CONSERVATIVE.normal_floor, plan_torque=None):
    model, cfg = models.get("minitaur"), builtin("minitaur")
    lim = cfg.motor_torque_limit
    # the plan may keep margins (friction, normal force, torque) the tracking can spend
    plan_set = dataclasses.replace(CONSERVATIVE, mu=plan_mu, normal_floor=plan_floor)
    plan_cfg = dataclasses.replace(cfg, motor_torque_limit=plan_torque or lim)
    pb = RecoveryProblem(model, plan_cfg, Method(horizon=horizon), plan_set)
    rec = None
    for rr in np.arange(2.0, r + 1e-9, 1.0):   # continuation along the ray, as the study
        rec = pb.solve(pb.initial_state(rr, direction), rec)
        assert rec.feasible, (rr, rec.attempts)
    step = pb.step_function(DT)
    xn, un = nominal(pb, rec, step)
    A, B = linearize_along(step, xn, un)
    d = pb.design.lqr
    Ad, Bd, Qd, Rd, Nd = c2d_lqr(d.A, d.B, d.Q, d.R, DT)
    _, S, _ = dlqr(Ad, Bd, Qd, Rd, Nd)
    # the motor torques' map to the virtual inputs at the equilibrium, from the two B's
    Au, Bu = linearize_along(step, np.array([pb.certificate.x_ss] * 2), np.array([pb.torque_eq]))
    J = np.linalg.lstsq(Bd, Bu[0], rcond=None)[0]
    law = tvlqr(A, B, Qd, J.T @ Rd @ J, S)
    # as a table would store it: every KNOT-th tick in float32, linear interpolation between
    # the torques are the plan's, piecewise constant over its control intervals: kept as they are
    K_t, xn_t = (fit(M, KNOT) for M in (law.K, xn[:len(un)]))
    un_t = un.astype(np.float32).astype(float)
    words = (law.K[0].size + xn.shape[1]) * (len(range(0, len(un), KNOT)) + 1) + rec.torques.size
    print(f"table: a knot every {KNOT} ms, float32: {words} words, {4 * words / 1024:.1f} kB")
    mu, (il, _, _) = CONSERVATIVE.mu, pb.index
    print(f"planned with mu {plan_mu:g}, normal force >= {plan_floor:g} N, |tau| <= {plan_torque or lim:g} N m; "
          f"run with mu {mu:g}, |tau| <= {lim:g} N m")
    lo, hi = pb.reach
    print(f"nominal: {rec.x0[1]:.4f} rad gamma, {len(un)} ticks; the TVLQR's |K| up to {np.abs(law.K).max():.1f}")

    contact = ContactLimits(mu=mu, margin=0.05, floor=2.0, torque=lim)

    def project(x, tq):
        """The torque nearest ``tq`` keeping the toe's force in the cone (mu minus 0.05), its
        normal force >= 2 N and the motors in their limits (design.contact); the ground force
        is affine in the torques at a state. No such torque: the motors' clamp (the run counts
        the slip)."""
        g0 = np.array(pb.grf(x, np.zeros(2))).ravel()
        G = np.array([np.array(pb.grf(x, e)).ravel() - g0 for e in np.eye(2)]).T
        out, ok = project_torques(tq, *admissible_rows(G, g0, contact))
        return out if ok else np.clip(tq, -lim, lim)

    def join(x0):
        """The tick to start tracking from: the nominal's least cost-to-go from x0 (LQR-trees'
        time-indexed funnels: a start nearer upright joins the plan later); 0 unless JOIN."""
        if not JOIN:
            return 0
        d = x0[None] - xn[:len(un)]
        return int(np.argmin(np.einsum("ki,kij,kj->k", d, law.S[:len(un)], d)))

    def run(x0, t_total=horizon + 1.5):
        x, worst_fric, worst_n = np.array(x0, float), np.inf, np.inf
        k0 = join(x)
        for k in range(k0, k0 + round(t_total / DT)):
            if k < len(un) and not LQR_ONLY:
                tq = un_t[k] - K_t[k] @ (x - xn_t[k])
            else:
                tq = pb.lqr_torques(x)   # clamped to the plan's limit; the clamp below is the motors'

            tq = project(x, tq) if PROJECT else np.clip(tq, -lim, lim)
            g = np.array(pb.grf(x, tq)).ravel()
            worst_n, worst_fric = min(worst_n, g[1]), min(worst_fric, mu * g[1] - abs(g[0]))
            if not lo < x[il] < hi:
                return False, False, worst_n, worst_fric
            x = np.array(step(x, tq)).ravel()
            if not np.all(np.isfinite(x)):
                return False, False, worst_n, worst_fric
        caught = pb.V(x) <= pb.certificate.level
        return caught, caught and worst_n >= 0 and worst_fric >= 0, worst_n, worst_fric

    rows = []
    offsets = [float(v) for v in os.environ.get("OFFSETS", "-1.5 -1 -0.5 0 0.5 1 1.5").split()]
    for dr in offsets:
        for dd in (-10.0, 0.0, 10.0):
            x0 = pb.initial_state(r + dr, direction + dd)
            caught, strict, n_min, f_min = run(x0)
            rows.append((r + dr, direction + dd, caught, strict))
            print(f"  {r + dr:5.2f} deg along {direction + dd:5.1f} (joins at {join(x0)} ms): caught {caught!s:5}, strict {strict!s:5} "
                  f"(least normal force {n_min:7.2f} N, least friction margin {f_min:7.2f} N)", flush=True)
    print(f"caught {sum(c for *_, c, _ in rows)} of {len(rows)}, strictly {sum(s for *_, s in rows)}")


if __name__ == "__main__":
    args = [float(a) for a in sys.argv[1:]] or [6.0, 45.0, 1.5]
    main(*args)
