"""The leg-mass study: the massless-leg design on minitaur_legs with leg mass, up to where the
upright loop is lost.
"""
from __future__ import annotations

import numpy as np

from modelgen.studies import plots
from modelgen.studies.basin import RESOLUTION_DEG, radii
from modelgen.studies.pages import (RADIUS_HEADER, StudyResult, claim, claims_md, markdown_table, preamble,
                                    radius_cells, write_csv, write_results)
from modelgen.symbolic import models
from modelgen.symbolic.linearization import equilibrium_values

LEGMASS_FRACTIONS = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 15.0, 20.0, 25.0, 30.0)  # % of the body mass
LINK_COUNT = 8            # links of the two hind legs (two L1 and two L2 each), equal masses as in the URDF
PAPER_LEG_MASS = 0.15     # kg per leg, paper section 2.2
URDF_LINK_MASS = 0.05     # kg per link, bullet3 minitaur.urdf (../shared/spec/minitaur.md)
LOSS_RESOLUTION = 0.25    # % of the body mass: bisection on the fraction where the upright loop is lost


def leg_plant(cfg, fraction_pct):
    link = fraction_pct / 100 * cfg.parameters["m"] / LINK_COUNT
    return {"m_u": link, "m_l": link}


def study_legmass(model, cfg, opts, out):
    """The massless-leg assumption (paper 2.2): the design for the massless model run on
    minitaur_legs, whose 5-bar links have mass, from 0 to 30 % of the body mass in the legs."""
    name, title = "legmass", "Leg mass: the massless design on plants with massive legs"
    plant_model = models.get("minitaur_legs")
    m = cfg.parameters["m"]
    rows, cases, by_f = [], [], {}
    for f in LEGMASS_FRACTIONS:
        plant = leg_plant(cfg, f)
        r = radii(model, cfg, opts, plant, plant_model=plant_model)
        by_f[f] = r
        u_eq = equilibrium_values(plant_model, {**cfg.parameters, **plant})[1]
        rows.append([f"{f:g}", f"{plant['m_u'] * 1000:.1f}", f"{u_eq[0]:.2f}", *radius_cells(r)])
        cases.append({"case": f"leg mass {f:g} % of the body", "leg_mass_fraction_pct": f, "plant_model":
                      plant_model.name, "plant": plant, "plant_F_eq_N": round(float(u_eq[0]), 6), **r.as_dict()})

    def upright(f):
        rho = opts.program(model, cfg, leg_plant(cfg, f), plant_model=plant_model).spectral_radius
        return bool(np.isfinite(rho) and rho < 1)

    lost_at = None  # (stable below, unstable at) in % of m
    unstable = [f for f in LEGMASS_FRACTIONS if not by_f[f].linearly_stable]
    if unstable and by_f[LEGMASS_FRACTIONS[0]].linearly_stable:
        hi = unstable[0]
        lo = max(f for f in LEGMASS_FRACTIONS if f < hi)
        while hi - lo > LOSS_RESOLUTION:
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if upright(mid) else (lo, mid)
        lost_at = (lo, hi)
    paper_f = 100 * 2 * PAPER_LEG_MASS / m
    urdf_f = 100 * LINK_COUNT * URDF_LINK_MASS / m
    r0, rp = by_f[0.0], radii(model, cfg, opts, leg_plant(cfg, paper_f), plant_model=plant_model)
    ru = radii(model, cfg, opts, leg_plant(cfg, urdf_f), plant_model=plant_model)
    cases += [{"case": f"paper's leg mass ({PAPER_LEG_MASS:g} kg per leg, {paper_f:g} %)", "leg_mass_fraction_pct":
               paper_f, "plant_model": plant_model.name, "plant": leg_plant(cfg, paper_f), **rp.as_dict()},
              {"case": f"URDF link masses ({URDF_LINK_MASS:g} kg per link, {urdf_f:g} %)", "leg_mass_fraction_pct":
               urdf_f, "plant_model": plant_model.name, "plant": leg_plant(cfg, urdf_f), **ru.as_dict()}]
    change = rp.radius_min - r0.radius_min
    negligible = abs(change) <= RESOLUTION_DEG and rp.linearly_stable
    claims = [claim("the leg mass (about 150 g per leg vs 5 kg body) can be neglected", "negligible",
                     f"worst-direction radius {r0.radius_min:.1f} deg massless, {rp.radius_min:.1f} deg with the "
                     f"paper's leg mass ({paper_f:g} %); paper line {r0.radius_paper_line:.1f} / "
                     f"{rp.radius_paper_line:.1f} deg",
                     "reproduced" if negligible else "contradicted",
                     "criterion: negligible if the massless design's worst-direction radius on the massive plant "
                     f"moves by at most the bisection resolution ({RESOLUTION_DEG:g} deg); it moves by "
                     f"{change:+.1f} deg" + (f", and the loop is lost at {lost_at[1]:.2f} % leg mass"
                                             if lost_at else ""))]
    loss_text = (f"between {lost_at[0]:.2f} and {lost_at[1]:.2f} % of the body mass (bisection to "
                 f"{LOSS_RESOLUTION:g} %): there the sampled closed loop's spectral radius reaches 1"
                 if lost_at else f"not lost up to {LEGMASS_FRACTIONS[-1]:g} %")
    header = ["leg mass (% of body)", "per link (g)", "plant's upright F (N)", *RADIUS_HEADER]
    write_csv(out / f"{name}.csv", header, rows)
    results = write_results(out, name, model, cfg, opts, cases, claims)
    plots.radius(list(LEGMASS_FRACTIONS), [by_f[f].radius_min for f in LEGMASS_FRACTIONS], out / f"{name}.png",
                 xlabel="leg mass (% of body mass)", extra=[("paper's line", [by_f[f].radius_paper_line
                                                                             for f in LEGMASS_FRACTIONS])],
                 marks=[("paper 150 g/leg", paper_f), ("URDF links", urdf_f)])
    md = [f"# {title}", "", preamble(cfg, opts, model), "",
          f"- plant: `{plant_model.name}` (built in): the same stance model with the {LINK_COUNT} links of the two "
          "hind legs as thin rods of equal mass (m_u = m_l, as in bullet3's URDF), their positions from the "
          "5-bar's closed-form kinematics (eq. 3-4); with zero link mass it is the massless model (`modelgen "
          "verify --model minitaur_legs` proves it symbolically)",
          f"- controller: the massless design above (feed-forward F = m g = {m * cfg.parameters['g']:.2f} N, gains "
          "from the massless linearization), unchanged on every plant",
          "", "Paper 2.2: the leg mass and inertia are significantly smaller than the body's and can be neglected "
          f"(each leg about {PAPER_LEG_MASS * 1000:g} g, body about 5 kg).", "",
          markdown_table(header, rows), "", f"![{name}]({name}.png)", "",
          f"At the paper's leg mass ({paper_f:g} %): worst-direction radius {rp.radius_min:.1f} deg, paper line "
          f"{rp.radius_paper_line:.1f} deg; at the URDF's link masses ({urdf_f:g} %): {ru.radius_min:.1f} / "
          f"{ru.radius_paper_line:.1f} deg.", "",
          f"The massless design's upright closed loop is lost {loss_text}. The plant itself keeps its upright "
          "equilibrium at every leg mass (the links are symmetric about the leg), with the larger F in the table; "
          "the controller's feed-forward does not know it, and the l gain absorbs the difference.", "",
          *claims_md(claims)]
    (out / f"{name}.md").write_text("\n".join(md))
    return StudyResult(name, title, [f"{name}.md", f"{name}.csv", f"{name}.png", results])
