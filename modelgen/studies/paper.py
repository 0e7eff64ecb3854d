"""The paper's studies (section 3): tables 1-2 (parameter errors), figure 2 (the basin), the
derivative-gain cap (the gains study) and figure 7 (toe liftoff).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from modelgen.design.gains import linear_design
from modelgen.errors import InputError
from modelgen.sim import simulate
from modelgen.studies import plots
from modelgen.studies.basin import basin_map, diagonal, radii, x0_grid
from modelgen.studies.pages import (RADIUS_HEADER, StudyResult, claim, claims_md, ic_text, line_claim, markdown_table,
                                    pair_text, preamble, radius_cells, write_csv, write_results)

PAPER_TABLE1 = {0: (15, 75), 1: (15, 75), 2: (10, 80), 5: None}   # mass error % -> (gamma0, phi0) deg
PAPER_TABLE2 = {0: (15, 75), 1: (15, 75), 3: (12, 78), 5: (5, 85)}  # lower-link error %



def error_table_study(name, title, model, cfg, opts, out: Path, errors, perturb, paper, what):
    rows, basins, cases, claims = [], [], [], []
    for e in errors:
        plant = perturb(e)
        b = basin_map(model, cfg, opts, plant)
        d = diagonal(model, cfg, opts, plant)
        r = radii(model, cfg, opts, plant)
        if e in paper:
            claims.append(line_claim(what, e, paper[e], r))
        basins.append((f"{what} {e:g}%", b))
        rows.append([f"{e:g}", ic_text(d), pair_text(paper[e]) if e in paper else "-", *radius_cells(r),
                     f"{100 * b.fraction():.1f}"])
        cases.append({"case": f"{what} {e:g} %", "plant": plant, **r.as_dict(), "map_converging_fraction":
                      round(b.fraction(), 6), "paper": paper.get(e)})
    header = [f"{what} (%)", "largest converging (gamma0, phi0) deg, ours", "paper", *RADIUS_HEADER,
              "converging cells (%)"]
    write_csv(out / f"{name}.csv", header, rows)
    results = write_results(out, name, model, cfg, opts, cases, claims)
    plots.basins(basins, title, out / f"{name}.png")
    md = [f"# {title}", "", preamble(cfg, opts, model), "", markdown_table(header, rows), "",
          f"![{name}]({name}.png)", "", *claims_md(claims)]
    (out / f"{name}.md").write_text("\n".join(md))
    return StudyResult(name, title, [f"{name}.md", f"{name}.csv", f"{name}.png", results])


def study_table1(model, cfg, opts, out):
    m = cfg.parameters["m"]
    return error_table_study("table1_mass_error", "Table 1: basin of attraction vs mass error", model, cfg, opts,
                              out, [0, 1, 2, 5], lambda e: {"m": m * (1 + e / 100)}, PAPER_TABLE1, "mass error")


def study_table2(model, cfg, opts, out):
    L2 = cfg.parameters["L2"]
    return error_table_study("table2_leg_error", "Table 2: basin of attraction vs lower-link length error", model,
                              cfg, opts, out, [0, 1, 3, 5], lambda e: {"L2": L2 * (1 + e / 100)}, PAPER_TABLE2,
                              "lower-link error")


def study_fig2(model, cfg, opts, out):
    name, title = "fig2_leg_length_error", "Fig. 2: initial leg-length error"
    l_errors_cm = [0.0, 0.12, 1.0, 5.0]
    angle_errors = [(4, -4), (4, -2), (4, 0)]
    series = []
    x_eq = x0_grid(model, cfg, [0.0], [0.0])[0]
    prog = opts.program(model, cfg)
    rows = []
    for le in l_errors_cm:
        for g0, p0 in angle_errors:
            x0 = x_eq.copy()
            x0[0] += le / 100
            x0[1] += np.radians(g0)
            x0[2] += np.radians(p0)
            tr = simulate(prog, x0, seed=opts.seed)
            series.append((f"l0 +{le:g} cm, ({g0}, {p0}) deg", tr))
            rows.append([f"{le:g}", f"({g0}, {p0})", tr.outcome, f"{tr.metrics['t_end']:.3f}"])
    plots.series(series, title, out / f"{name}.png")
    # beyond the paper: basin radius (bisection) as a function of the l(0) error
    radius_rows, cases = [], []
    sweep = [0.0, 0.06, 0.12, 0.25, 0.5, 1.0, 2.0, 3.0, 5.0]
    by_error = {}
    for le in sweep:
        r = radii(model, cfg, opts, l0_error=le / 100)
        by_error[le] = r
        radius_rows.append([f"{le:g}", *radius_cells(r)])
        cases.append({"case": f"l(0) error {le:g} cm", "l0_error_m": le / 100, **r.as_dict()})
    plots.radius(sweep, [by_error[le].radius_min for le in sweep], out / f"{name}_radius.png")
    r0, r12 = by_error[0.0], by_error[0.12]
    if r12.radius_min < 3.0 <= r0.radius_min:
        verdict, reason = "reproduced", "the 1.2 mm error takes the worst-direction radius below 3 deg"
    elif r0.radius_min < 3.0:
        verdict = "not reproduced"
        reason = (f"our worst-direction radius is below 3 deg even with no l(0) error ({r0.radius_min:.1f} deg: the "
                  "hip torque saturates off the paper's line); 1.2 mm changes it by "
                  f"{r12.radius_min - r0.radius_min:+.1f} deg")
    else:
        verdict, reason = "contradicted", f"with 1.2 mm the radius stays at {r12.radius_min:.1f} deg >= 3 deg"
    claims = [claim("1.2 mm of l(0) error shrinks the basin below a 3 deg ball", "< 3 deg",
                     f"worst-direction radius {r0.radius_min:.1f} deg (0 mm), {r12.radius_min:.1f} deg (1.2 mm); "
                     f"paper line {r0.radius_paper_line:.1f} / {r12.radius_paper_line:.1f} deg", verdict, reason)]
    results = write_results(out, name, model, cfg, opts, cases, claims)
    header = ["l(0) error (cm)", "(gamma0, phi0) error (deg)", "outcome", "t_end (s)"]
    rheader = ["l(0) error (cm)", *RADIUS_HEADER]
    write_csv(out / f"{name}.csv", header, rows)
    write_csv(out / f"{name}_radius.csv", rheader, radius_rows)
    md = [f"# {title}", "", preamble(cfg, opts, model), "",
          "Paper: with 1.2 mm of l(0) error the basin in (gamma, phi) is smaller than a ball of radius 3 deg "
          "(about the IMU error).", "", markdown_table(header, rows), "", f"![{name}]({name}.png)", "",
          "## Basin radius vs l(0) error (beyond the paper)", "", markdown_table(rheader, radius_rows), "",
          f"![{name} radius]({name}_radius.png)", "", *claims_md(claims)]
    (out / f"{name}.md").write_text("\n".join(md))
    return StudyResult(name, title, [f"{name}.md", f"{name}.csv", f"{name}.png", f"{name}_radius.csv",
                                     f"{name}_radius.png", results])


def weights_for_the_cap(model, cfg, scales=tuple(10.0 ** k for k in range(0, 9))) -> list:
    """The paper's footnote: lower derivative gains "by adjustment of the LQR cost structure".
    Scale R by each factor and record the largest gain on the capped rates (and the loop's
    spectral radius); as R grows the gains tend to the minimum-energy stabilizer's."""
    cols = [len(model.coordinates) + i for i in (cfg.derivative_cap_coordinates or range(len(model.coordinates)))]
    rows = []
    for sc in scales:
        d, _, _ = linear_design(model, dataclasses.replace(cfg, R=cfg.R * sc))
        rho = float(np.max(np.abs(np.linalg.eigvals(d.Ad - d.Bd @ d.K_discrete))))
        rows.append((sc, float(np.max(np.abs(d.K_discrete[:, cols]))), rho))
    return rows


def study_gains(model, cfg, opts, out):
    name, title = "fig5_6_reduced_gains", "Fig. 5-6: unrestricted vs reduced derivative gains"
    basins, series, rows, cases = [], [], [], []
    x0 = x0_grid(model, cfg, [4.0], [-4.0])[0]
    for label, gains in (("unrestricted LQR gains", None), (f"derivative gains capped at {cfg.derivative_gain_cap:g}",
                                                              "reduced")):
        b = basin_map(model, cfg, opts, gains=gains)
        d = diagonal(model, cfg, opts, gains=gains)
        r = radii(model, cfg, opts, gains=gains)
        basins.append((label, b))
        tr = simulate(opts.program(model, cfg, gains=gains), x0, seed=opts.seed)
        series.append((label, tr))
        rows.append([label, ic_text(d) if r.linearly_stable else "none (linearly unstable)", *radius_cells(r),
                     f"{100 * b.fraction():.1f}", tr.outcome])
        cases.append({"case": label, **r.as_dict(), "map_converging_fraction": round(b.fraction(), 6)})
        capped = r
    if capped.linearly_stable and capped.radius_min > 0:
        verdict, reason = "reproduced", "the capped loop is stable and keeps a (smaller) basin"
    else:
        verdict = "contradicted"
        capped_names = [model.coordinates[i].name + "'" for i in
                        (cfg.derivative_cap_coordinates or range(len(model.coordinates)))]
        reason = (f"capping the {', '.join(capped_names)} gains at {cfg.derivative_gain_cap:g} makes our sampled loop linearly unstable (spectral radius "
                  f"{capped.spectral_radius:.6f}): no basin; the paper's footnote suggests reaching low gains "
                  "through the LQR weights instead of clipping")
    claims = [claim("with reduced derivative gains a basin still exists, much smaller", "smaller basin",
                     f"worst-direction radius {capped.radius_min:.1f} deg, linearly "
                     f"{'stable' if capped.linearly_stable else 'unstable'}", verdict, reason)]
    weights = weights_for_the_cap(model, cfg)
    reach = [w for w in weights if w[1] <= cfg.derivative_gain_cap]
    wrows = [[f"{sc:g}", f"{g:.2f}", f"{rho:.6f}"] for sc, g, rho in weights]
    claims.append(claim("footnote: lower derivative gains can be reached through the LQR cost", f"gains <= "
                         f"{cfg.derivative_gain_cap:g}", f"largest capped-rate gain {weights[-1][1]:.1f} at R x "
                         f"{weights[-1][0]:g}", "reproduced" if reach else "not reproduced",
                         f"R x {reach[0][0]:g} brings them under the cap" if reach else
                         "scaling R lowers them only to the minimum-energy stabilizer's gains, which stay above the "
                         "cap (other Q structures are not searched)"))
    header = ["gains", "largest converging (gamma0, phi0) deg", *RADIUS_HEADER, "converging cells (%)",
              f"outcome from (4, -4) deg in {opts.settings.t_final:g} s"]
    write_csv(out / f"{name}.csv", header, rows)
    results = write_results(out, name, model, cfg, opts, cases, claims)
    plots.basins(basins, title, out / f"{name}.png")
    plots.series(series, title + ": from (gamma0, phi0 - 90) = (4, -4) deg", out / f"{name}_series.png")
    md = [f"# {title}", "", preamble(cfg, opts, model), "",
          "Paper: with reduced gains a basin still exists but is much smaller.", "",
          markdown_table(header, rows), "", f"![{name}]({name}.png)", "", f"![{name} series]({name}_series.png)", "",
          "## Lower gains through the weights (R scaled)", "",
          markdown_table(["R scale", "largest gain on the capped rates", "discrete spectral radius"], wrows), "",
          *claims_md(claims)]
    (out / f"{name}.md").write_text("\n".join(md))
    return StudyResult(name, title, [f"{name}.md", f"{name}.csv", f"{name}.png", f"{name}_series.png", results])


def study_fig7(model, cfg, opts, out):
    name, title = "fig7_ground_reaction", "Fig. 7: ground reaction forces, liftoff marked"
    if model.com is None:
        raise InputError(f"model {model.name} has no COM: no ground reaction force to study")
    series, rows = [], []
    x0 = x0_grid(model, cfg, [4.0], [-4.0])[0]
    for label, gains in (("unrestricted", None), ("reduced", "reduced")):
        if gains and cfg.derivative_gain_cap is None:
            continue
        tr = simulate(opts.program(model, cfg, gains=gains), x0, seed=opts.seed)
        series.append((label, tr))
        lo = tr.metrics["liftoff_time"]
        rows.append([label, tr.outcome, f"{tr.metrics['min_normal_force']:.2f}",
                     "none" if lo < 0 else f"{lo:.3f}",
                     "none" if tr.metrics["slip_time"] < 0 else f"{tr.metrics['slip_time']:.3f}"])
    header = ["gains", "outcome (pinned toe)", "min normal force (N)", "liftoff at (s)",
              f"slip (mu = {opts.settings.mu:g}) at (s)"]
    write_csv(out / f"{name}.csv", header, rows)
    plots.series(series, title + ": from (4, -4) deg", out / f"{name}.png", grf=True)
    # contact as an outcome: the basin with the toe pinned, and with liftoff and slip as failures
    cases, contact_rows = [], []
    for mode, st in (("pinned toe", dataclasses.replace(opts.settings, strict_contact=False)),
                     (f"strict: liftoff or slip (mu = {opts.settings.mu:g}) fails",
                      dataclasses.replace(opts.settings, strict_contact=True))):
        r = radii(model, cfg, opts, settings=st)
        contact_rows.append([mode, *radius_cells(r)])
        cases.append({"case": mode, "mu": opts.settings.mu, **r.as_dict()})
    reduced = [row for row in rows if row[0] == "reduced"]
    if not reduced:
        claims = [claim("reduced gains lift the toe off", "liftoff", "no reduced gains configured", "not testable",
                         "the config has no lqr.derivative_gain_cap")]
    elif reduced[0][3] != "none":
        claims = [claim("reduced gains lift the toe off", "liftoff", f"liftoff at {reduced[0][3]} s", "reproduced",
                         "the normal force crosses zero from (4, -4) deg")]
    else:
        claims = [claim("reduced gains lift the toe off", "liftoff",
                         f"no liftoff in {opts.settings.t_final:g} s, min normal force {reduced[0][2]} N", "not reproduced",
                         "our capped loop is linearly unstable but diverges slowly (spectral radius just above 1): it "
                         "falls without a normal-force excursion within the horizon")]
    strict, pinned = cases[1], cases[0]
    claims.append(claim("the pinned-toe model holds (no slip, no liftoff) for the stabilised stance", "assumed",
                         f"worst-direction radius {pinned['radius_min_deg']:.1f} deg pinned, "
                         f"{strict['radius_min_deg']:.1f} deg with slip at mu = {opts.settings.mu:g}",
                         "not reproduced" if strict["radius_min_deg"] < pinned["radius_min_deg"] else "reproduced",
                         "the hip torque saturates at t = 0 off the paper's line and the toe's friction ratio "
                         "exceeds mu: counting slip as failure shrinks the basin"))
    results = write_results(out, name, model, cfg, opts, cases, claims)
    md = [f"# {title}", "", preamble(cfg, opts, model), "",
          "Paper: with reduced gains the normal component of the ground reaction force crosses zero: the toe "
          "lifts off and the pinned-toe model stops holding.", "", markdown_table(header, rows), "",
          f"![{name}]({name}.png)", "",
          "## Contact as an outcome (unrestricted gains)", "",
          f"The friction coefficient mu = {opts.settings.mu:g} is an assumption (rubber toe on a hard floor; the "
          "paper states none); slip is |GRF_x| > mu GRF_y at any tick.", "",
          markdown_table(["contact model", *RADIUS_HEADER], contact_rows), "", *claims_md(claims)]
    (out / f"{name}.md").write_text("\n".join(md))
    return StudyResult(name, title, [f"{name}.md", f"{name}.csv", f"{name}.png", results])
