"""The recoverable study: the physical limit of recovery under the motor-torque limit and the
ground (studies.recoverable), beside the LQR's basin.
"""
from __future__ import annotations

import json

import numpy as np

from modelgen.studies import plots
from modelgen.studies.basin import N_DIRECTIONS, PAPER_LINE_DEG, RESOLUTION_DEG, radii
from modelgen.studies.pages import StudyResult, claim, claims_md, criteria_text, markdown_table, write_csv
from modelgen.studies.recoverable import GroundModel, check_recovery, problem_for, ray_limits


def study_recoverable(model, cfg, opts, out):
    """The physical limit (issue 12): per direction, the largest initial error from which some
    admissible motor-torque history returns the model to the LQR's certified neighbourhood,
    by trajectory optimisation (design.recoverable), beside the default design's basin radius."""

    name, title = "recoverable", "The physical limit: the largest recoverable error, any controller"
    # quick runs (tests, --grid < 11): 4 directions (the paper's line among them), 4 deg resolution
    quick = opts.grid < 11
    # 5 ms RK4 steps (50 intervals x 4 substeps over 1 s): near the limit the recoveries fold the
    # leg to its reach with l' ~ 1 m/s, where 10 ms steps left replay defects of 0.03 (5 ms: 4e-4)
    intervals, substeps, resolution = 50, 4, (4.0 if quick else 0.5)
    ground = GroundModel(mu=opts.settings.mu)
    # successes take 30-170 IPOPT iterations here; a solve still failing at 400 counts as no
    # recovery found (the radius is then the largest error with a recovery found in 400)
    max_iter = 400
    kw = dict(horizon=1.0, intervals=intervals, substeps=substeps, ground=ground,
              ipopt={"max_iter": max_iter, "max_wall_time": 300.0})  # the iteration limit decides
    problem = problem_for(model, cfg, kw)
    all_angles = [float(a) for a in np.arange(N_DIRECTIONS) * 360.0 / N_DIRECTIONS]
    angles = [0.0, 90.0, 180.0, PAPER_LINE_DEG] if quick else all_angles
    rays = ray_limits(model, cfg, angles, opts.executor, kw, progress=opts.progress, r_max=45.0,
                      resolution=resolution)
    lqr = radii(model, cfg, opts)
    lqr_at = dict(zip(all_angles, lqr.radius_deg))
    lqr_min = min(lqr_at[a] for a in angles)  # over the same directions
    worst = min(rays, key=lambda r: r.radius_deg)
    check = check_recovery(problem, worst.recovery) if worst.recovery is not None else None
    rows, cases = [], []
    for ray in rays:
        r_lqr = lqr_at[ray.direction_deg]
        fail = "none up to 45" if not np.isfinite(ray.first_failure_deg) else f"{ray.first_failure_deg:.2f}"
        last = ray.solves[-1][1] if ray.solves else "-"
        rows.append([f"{ray.direction_deg:g}", f"{ray.radius_deg:.2f}", fail, f"{r_lqr:.1f}", len(ray.solves), last])
        cases.append({"direction_deg": ray.direction_deg, "radius_deg": round(ray.radius_deg, 4),
                      "first_failure_deg": ray.first_failure_deg if np.isfinite(ray.first_failure_deg) else None,
                      "lqr_radius_deg": r_lqr,
                      "solves": [{"r_deg": round(r, 4), "status": st, "iterations": it} for r, st, it in ray.solves]})
    r_min = min(r.radius_deg for r in rays)
    ratio = r_min / lqr_min if lqr_min > 0 else float("inf")
    # the paper blames LQR, not the hardware: judged by whether the actuators allow clearly more
    # than the LQR's basin (worst directions; the limit's bracket is `resolution`, the LQR's 0.1 deg)
    gap = (r_min - resolution) / (lqr_min + RESOLUTION_DEG) if lqr_min + RESOLUTION_DEG > 0 else 0
    claims = [claim("Sec. 4: local LQR designs are too fragile for Minitaur's stance; the limit is the design, "
                     "not the actuators", "LQR fails; nonlinear control pursued",
                     f"with these motors recoveries exist from {r_min:.1f} deg in the worst direction; the default "
                     f"LQR's basin there is {lqr_min:.1f} deg ({ratio:.1f}x less)",
                     "reproduced" if gap >= 1.5 else "contradicted",
                     f"criterion: the physical limit at least 1.5x the LQR radius after taking the brackets against "
                     f"the claim ((limit - {resolution:g}) / (LQR + {RESOLUTION_DEG:g}) = {gap:.2f}); IPOPT is local, "
                     "so the limit is a recovery found, not a bound proven")]
    results = {"study": name, "config_sha256": cfg.digest, "recoverable_radius_min_deg": round(r_min, 4),
               "recoverable_radius_paper_line_deg": round(rays[angles.index(PAPER_LINE_DEG)].radius_deg, 4),
               "resolution_deg": resolution, "r_max_deg": 45.0, "horizon_s": problem.horizon, "directions_deg": angles,
               "discretisation": {"intervals": intervals, "rk4_substeps": substeps}, "ipopt_max_iter": max_iter,
               "ground_model": ground.text(cfg), "terminal_set": "V(x) <= level of the simulator's convergence "
               f"certificate (level {problem.certificate.level:.6g})", "solver": "CasADi Opti + IPOPT (local)",
               "default_lqr": lqr.as_dict(), "worst_direction_check": check, "cases": cases, "claims": claims,
               "criteria": criteria_text(model, cfg, opts)}
    (out / f"{name}.json").write_text(json.dumps(results, indent=2, default=float) + "\n")
    header = ["direction (deg)", f"recoverable radius (deg, +{resolution:g})", "first error without a recovery (deg)",
              f"default LQR radius (deg, +-{RESOLUTION_DEG:g})", "IPOPT solves", "last status"]
    write_csv(out / f"{name}.csv", header, rows)
    plots.radius(angles, [r.radius_deg for r in rays], out / f"{name}.png", xlabel="direction in (gamma0, phi0 - 90) (deg)",
                 extra=[("default LQR basin radius", [lqr_at[a] for a in angles])], marks=[("paper's line", PAPER_LINE_DEG)],
                 label="recoverable (any controller)")
    chk = ([f"- worst direction {worst.direction_deg:g} deg, recovery at {worst.radius_deg:.2f} deg checked "
            f"independently: every shooting interval replayed by adaptive RK45 from its node ends within "
            f"{check['max_interval_defect']:.2g} of the next node; along the replays the normal force stays >= "
            f"{check['min_normal_force_N']:.3g} N and the friction margin mu N - |T| >= "
            f"{check['min_friction_margin_N']:.3g} N (negative: the node-wise constraints are violated between "
            f"nodes) and the leg stays {1000 * check['min_reach_margin_m']:.2g} mm inside its reach (the margin at "
            f"the nodes is {1000 * ground.reach_margin:g} mm); the closed-loop simulator started where the recovery "
            f"ends: **{check['handover_outcome']}**. "
            f"Replayed open loop over the whole second, the same input leaves the plan by "
            f"{check['open_loop_replay_end_error']:.3g} (the upright plant is open-loop unstable: a plan is followed "
            "only under feedback)."] if check else ["- no recovery found in any direction"])
    md = [f"# {title}", "",
          "Per direction in (gamma0, phi0 - 90), the largest initial error (zero initial velocities, leg at delta) "
          "from which *some* admissible motor-torque history brings the stance model into the set where the "
          "simulator calls a run converged, from which the LQR holds it. Direct multiple shooting in CasADi, "
          f"IPOPT, horizon {problem.horizon:g} s, {intervals} intervals of piecewise-constant hip torques, each "
          f"integrated by RK4 with {substeps} substeps; doubling from 2 deg, then bisection to {resolution:g} deg; "
          f"at most {max_iter} IPOPT iterations per solve (a failed warm start is retried cold); each solve's "
          "status is in recoverable.json.", "",
          f"- ground model: {ground.text(cfg)}",
          f"- terminal set: V(x) = (x - x_ss)' P (x - x_ss) <= {problem.certificate.level:.4g} (the simulator's "
          "convergence certificate of the default design)",
          "- what the radius means: within this model, horizon and these node-wise constraints, no controller with "
          "these actuators recovers from farther out *if IPOPT's failures are infeasibilities*; IPOPT is a local "
          "solver, so a failure is not a proof, and the radius is the largest error at which a recovery was found "
          "(a lower bound of the true limit of this model, an upper bound for controllers only where failures are "
          "real); trajectories near the limit are acrobatic, with the constraints active", "",
          markdown_table(header, rows), "", f"![{name}]({name}.png)", "",
          f"Worst direction: {r_min:.2f} deg (the default LQR design: {lqr_min:.1f} deg, "
          f"{ratio:.1f}x less); on the paper's line: {rays[angles.index(PAPER_LINE_DEG)].radius_deg:.2f} deg "
          f"(LQR {lqr.radius_paper_line:.1f} deg).", "", *chk, "", *claims_md(claims)]
    (out / f"{name}.md").write_text("\n".join(md))
    return StudyResult(name, title, [f"{name}.md", f"{name}.csv", f"{name}.png", f"{name}.json"])
