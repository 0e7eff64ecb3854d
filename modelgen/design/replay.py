"""The check of a recovery that does not trust the optimiser (issue 23, section 2): every control
interval replayed from its first node by scipy's adaptive RK45 through the same forward dynamics
and the true 5-bar, and every constraint of the admissible set measured along the replay, between
the nodes as well as at them.

A recovery counts only if each of its worst margins is at least minus its tolerance:
"""
from __future__ import annotations

import numpy as np

# what the replay may miss by: the gap to a node (mixed units: m, rad, m/s, rad/s; one solve whose
# true dynamics left the leg's reach inside an interval had 9.2, issue 23), and each constraint.
# The gap measured on accepted recoveries is RK4's own error: at most 3.6e-5 at 5 ms steps and
# 7.5e-7 at 2.5 ms over the 16-direction conservative study, 1.2e-3 for a permissive recovery at
# 5 ms that swings the body 70 deg; the step's halving in the convergence shows it does not bind.
TOLERANCES = {"defect": 1e-2, "torque_Nm": 1e-6, "normal_N": 1.0, "friction_N": 1.0, "reach_m": 1e-3,
              "clearance_m": 1e-3, "pitch_deg": 0.1, "terminal_V": 1e-6}
SAMPLES_PER_STEP = 4   # replay samples between two nodes (the constraints hold at the nodes)


def margins(problem, rec, rtol: float = 1e-8) -> dict:
    """The worst margin of each constraint of ``problem.admissible`` along the replay of ``rec``
    (negative: violated by that much), and the largest defect; ``defect`` inf if a replay fails
    (the true dynamics leave the leg's reach)."""
    from scipy.integrate import solve_ivp  # 0.1 s to import; only replays integrate adaptively

    ad, (il, ig, ip) = problem.admissible, problem.index
    s, dt = problem.substeps, problem.method.control_interval
    lo, hi = problem.reach
    L = problem.body_length
    out = {"defect": 0.0, "torque_Nm": float(problem.cfg.motor_torque_limit - np.max(np.abs(rec.torques))),
           "normal_N": np.inf, "friction_N": np.inf, "reach_m": np.inf, "clearance_m": np.inf, "pitch_deg": np.inf,
           "terminal_V": float(problem.certificate.level - rec.terminal_V)}
    t_eval = np.linspace(0.0, dt, s * SAMPLES_PER_STEP + 1)
    with np.errstate(all="ignore"):
        for k in range(problem.intervals):
            tq = rec.torques[k]
            sol = solve_ivp(lambda t, y: np.array(problem.f(y, tq)).ravel(), (0.0, dt), rec.x[k * s], rtol=rtol,
                            atol=1e-10, t_eval=t_eval)
            if not sol.success or sol.y.shape[1] != len(t_eval) or not np.all(np.isfinite(sol.y)):
                out["defect"] = float("inf")
                return out
            ys = sol.y.T
            nodes = rec.x[k * s:(k + 1) * s + 1]
            out["defect"] = max(out["defect"], float(np.max(np.abs(ys[::SAMPLES_PER_STEP] - nodes))))
            G = np.array(problem.grf.map(len(ys))(ys.T, np.tile(tq, (len(ys), 1)).T))
            out["normal_N"] = min(out["normal_N"], float(np.min(G[1] - ad.normal_floor)))
            out["friction_N"] = min(out["friction_N"], float(np.min(ad.mu * G[1] - np.abs(G[0]))))
            l, g, p = ys[:, il], ys[:, ig], ys[:, ip]
            out["reach_m"] = min(out["reach_m"], float(np.min(np.minimum(l - lo - ad.reach_margin,
                                                                         hi - ad.reach_margin - l))))
            hip = l * np.cos(g)
            out["clearance_m"] = min(out["clearance_m"], float(np.min(np.minimum(hip, hip + L * np.sin(p)))
                                                               - ad.body_clearance))
            if ad.max_pitch_deg is not None:
                out["pitch_deg"] = min(out["pitch_deg"], float(ad.max_pitch_deg - np.max(np.abs(np.degrees(p) - 90))))
    return out


def violations(m: dict) -> list[str]:
    """The constraints (and the defect) the replay violates beyond their tolerances."""
    bad = ["defect"] if not m["defect"] <= TOLERANCES["defect"] else []
    return bad + [k for k in TOLERANCES if k != "defect" and not m[k] >= -TOLERANCES[k]]


def worst_pitch_deg(problem, rec) -> float:
    """How far the body swings from upright along the recovery (at the nodes)."""
    return float(np.max(np.abs(np.degrees(rec.x[:, problem.index[2]]) - 90.0)))
