"""The designs study: the weight search (studies.search) and the shipped designs under the
paper's conditions.
"""
from __future__ import annotations

import dataclasses
import json

from modelgen.about import EXAMPLES
from modelgen.config import load, read_text
from modelgen.studies import plots
from modelgen.studies.basin import PAPER_LINE_DEG, radii
from modelgen.studies.pages import StudyResult, claim, claims_md, criteria_text, markdown_table, write_csv
from modelgen.studies.physical_limit import (LIMIT_SET, convergence_md, limit_record, paper_plant_limit,
                                             paper_plant_path)
from modelgen.studies.search import (GROUPS, Conditions, bryson_scales, config_text, design_from, outcome_counts, score,
                                     weight_search)

SEARCH_SEED = 12         # the weight search's Sobol scramble (designs study): reproducible
SEARCH_N = 256           # Sobol candidates, then REFINE rounds of coordinate refinement
REFINE = 2               # (4 rounds found nothing beyond 2 from the 32-candidate start)
# issue 24's targets, worst direction: ideal sensors; the paper's conditions; ideal sensors and
# strict contact (a run that slips at mu or lifts off fails)
TARGETS_DEG = {"ideal_pinned": 8.0, "paper_pinned": 6.0, "ideal_strict": 5.0}
CASES = (("ideal", "pinned"), ("ideal", "strict"), ("paper", "pinned"), ("paper", "strict"))
OUTCOME_ERRORS_DEG = (0.0, 1.0, 2.0, 3.0)   # the errors whose runs are counted by outcome (paper's, pinned)
OUTCOME_RUNS = 256


def with_contact(model, cfg):
    """``cfg`` with a [contact] table at the reader's defaults (itself if it has one)."""
    if cfg.contact is not None:
        return cfg
    return dataclasses.replace(load(model, cfg.text + "\n[contact]\n", cfg.source), source=f"{cfg.source} + [contact]")


# the shipped design beyond LQR: [contact] with a trajectory library (its file beside it)
LIBRARY_EXAMPLE = "minitaur_recovery.toml"
# the shipped searched LQG: found by an earlier run of the search, a point today's Sobol set misses
ROBUST_EXAMPLE = "minitaur_robust.toml"


def shipped_example(model, name: str):
    """The shipped Minitaur config ``name`` (examples/), or None (another model)."""
    path = EXAMPLES / name
    if model.name != "minitaur" or not path.is_file():
        return None
    return load(model, read_text(path), str(path))


def shipped_library(model):
    """The shipped library design for ``model`` (its config), or None (another model)."""
    return shipped_example(model, LIBRARY_EXAMPLE)


def score_cases(model, cfg, opts, cond: Conditions) -> dict:
    """studies.Radii of ``cfg`` per case of CASES: ideal sensors (a run counts if it converges)
    or the paper's conditions (``cond``; converges or holds), the toe pinned or strict contact
    (liftoff, or slip at opts.settings.mu, fails the run)."""
    out = {}
    for sensors, contact in CASES:
        st = dataclasses.replace(opts.settings, strict_contact=contact == "strict")
        out[f"{sensors}_{contact}"] = (radii(model, cfg, opts, settings=st) if sensors == "ideal" else
                                       score(model, cfg, dataclasses.replace(opts, settings=st), cond))
    return out


def table_horizon(opts, configs) -> float:
    """The designs table's run length, one for every design and none cut short: the longest of
    the study's and of the configs' own [simulation] t_final (the library's recoveries last 1.5 s
    after its seed: at 2 s its radius under the paper's conditions was 2.6 deg, at 3 and 6 s 5.5),
    or the study's when --t-final asked for it."""
    own = [c.simulation.t_final for c in configs if c.simulation is not None and c.simulation.t_final]
    return opts.settings.t_final if opts.t_final_given else max([opts.settings.t_final, *own])


def true_limit_md(model, lim: dict | None) -> str:
    """The page's line on the true plant's limit (physical_limit.paper_plant_limit's record or None)."""
    head = "- the true plant's physical limit (the conditions' mass; any controller, ideal knowledge of the state; the "
    if lim is None:
        return (head + f"{LIMIT_SET} set): not shipped for this config and settings (`modelgen study recoverable "
                f"{paper_plant_path(model).name}` for the built-in's)")
    return (head + f"{lim['set']} set, {lim['source']}): {lim['radius_min_deg']:.2f} deg worst direction "
            f"({lim['worst_direction_deg']:g} deg), "
            + ("converged in every knob" if lim["converged"] else "NOT CONVERGED (not the limit)")
            + ": no design holds more in that set under the paper's conditions, whatever its sensors")


def study_designs(model, cfg, opts, out, extra_configs=()):
    """Issue 12, sections 2-3: designs under the paper's conditions (paper's sensors, 5 % mass,
    1.2 mm l(0) error, motor limits) against the physical limit: the default, the gyro rate,
    LQG (Kalman filter with the gyro), the best of a seeded weight and process-noise search on
    the executor, and any configs given."""

    name, title = "designs", "Designs under the paper's conditions, against the physical limit"
    cond = Conditions()
    lim = limit_record(model, cfg, opts, out)
    limit, limit_src = lim["radius_min_deg"], lim["source"]
    # the true plant's own limit bounds every design under these conditions (None: not shipped for cfg)
    true_lim = paper_plant_limit(model, cfg, cond.plant(cfg), opts)
    quick = opts.grid < 11
    n_search, refine = (4, 0) if quick else (SEARCH_N, REFINE)
    ones = {g: 1.0 for g in GROUPS}
    search = weight_search(model, cfg, opts, cond, n=n_search, seed=SEARCH_SEED, estimator="kalman", refine=refine)
    designs = [("default", cfg, "the config as given (rates by filtered differences)"),
               ("gyro", design_from(cfg, ones, "gyro", "gyro"), "default weights, pitch rate from the gyro, "
                "complementary pitch filter (1 s)"),
               ("lqg", design_from(cfg, {**ones, "process_noise": 1.0}, "kalman", "lqg"),
                "default weights, Kalman filter (encoders, IMU, gyro; process noise 1)"),
               ("search", search.best, f"best of {len(search.rows)} Kalman designs (Sobol seed {SEARCH_SEED}, "
                                       f"{n_search} candidates, {refine} refinement rounds)"),
               ("contact", with_contact(model, cfg), "the config with [contact] (its defaults): the law's motor "
                "torques projected to keep the toe's force inside the friction cone mu - margin")]
    library = shipped_library(model)
    if library is not None:
        pitch = library.library.settings.get("plan_max_pitch")
        designs.append(("library", library, f"examples/{LIBRARY_EXAMPLE}: [contact] and a trajectory library (TVLQR "
                        "along planned recoveries, selected by funnel outside the LQR's), rates filtered at 1 ms"
                        + ("" if pitch is None else f"; its plans keep the body within {pitch:g} deg of upright, outside "
                           f"the {lim['set']} set whose limit is below, so that limit does not bound it")))
    robust = shipped_example(model, ROBUST_EXAMPLE)
    if robust is not None:
        designs.append(("robust", robust, f"examples/{ROBUST_EXAMPLE}: the shipped searched LQG (Kalman filter, its "
                        "weights and process noise from an earlier run of the search)"))
    designs += [(c.source, c, "given") for c in extra_configs]
    search_t = opts.settings.t_final   # the search above scores its candidates at the study's
    t_table = table_horizon(opts, [c for _, c, _ in designs])
    opts = dataclasses.replace(opts, settings=dataclasses.replace(opts.settings, t_final=t_table))
    rows, entries, radii_list, cases, spread_rows = [], [], [], {}, []
    runs = 16 if quick else OUTCOME_RUNS
    for label, c, what in designs:
        by_case = score_cases(model, c, opts, cond)
        # a radius is judged by one noisy run per error: how many runs per error end how
        ends = {f"{e:g}": outcome_counts(model, c, opts, e, runs, opts.seed + 100 + k, cond)
                for k, e in enumerate(OUTCOME_ERRORS_DEG)}
        spread_rows.append([label] + [f"{n['fell']}, {n['not_converged']}" for n in ends.values()])
        r = by_case["paper_pinned"]
        cases[label] = by_case
        radii_list.append((label, r, c))
        entries.append({"name": label, "config": c.source, "estimator": c.estimator.kind, "description": what,
                        "weights": c.weights_rule, "radius_min_deg": round(r.radius_min, 3),
                        "radius_paper_line_deg": round(r.radius_paper_line, 3), **{"radii": r.as_dict()},
                        "cases": {k: {"radius_min_deg": round(v.radius_min, 3),
                                      "radius_paper_line_deg": round(v.radius_paper_line, 3), "radii": v.as_dict()}
                                  for k, v in by_case.items()},
                        "paper_pinned_outcomes": {"runs": runs, "by_error_deg": ends}})
        rows.append([label, c.estimator.kind, *(f"{by_case[f'{a}_{b}'].radius_min:.1f}" for a, b in CASES),
                     f"{r.radius_paper_line:.1f}", f"{r.radius_min / limit:.2f}" if limit > 0 else "-", what])
    best_label, best_r, best_cfg = max(radii_list, key=lambda lr: lr[1].radius_min)
    # the paper's claim 4 is about LQR-based designs: judged on the best without a [library]
    lin_label, lin_r, lin_cfg = max((t for t in radii_list if t[2].library is None), key=lambda lr: lr[1].radius_min)
    # the best of many noisy scores is optimistic (one noise seed per run): the winners again under
    # other seeds, and the claims judged on the spread
    spreads = {}
    for label, r, c in {best_label: (best_label, best_r, best_cfg), lin_label: (lin_label, lin_r, lin_cfg)}.values():
        spreads[label] = [r.radius_min] + [score(model, c, dataclasses.replace(opts, seed=opts.seed + k), cond).radius_min
                                           for k in (1, 2, 3, 4)]
        entries[[e["name"] for e in entries].index(label)]["radius_min_deg_other_seeds"] = [
            round(v, 3) for v in spreads[label][1:]]
    spread, lin_spread = spreads[best_label], spreads[lin_label]
    target = max(limit / 2, min(9.0, limit)) if limit >= 18 else limit / 2
    met = best_r.radius_min >= target
    # the best searched design as a config: the base TOML with its weights and estimator
    x, u = bryson_scales(search.best)
    toml = config_text(cfg.text, x, u, f"weights of the best design of `modelgen study designs` (seed {SEARCH_SEED}): "
                       f"worst-direction radius {search.best_radius:.2f} deg under the paper's conditions")
    pn = ", ".join(f"{v:.6g}" for v in search.best.estimator.process_noise)
    toml += ("\n[estimator]\n# the steady-state Kalman filter (encoders, IMU pitch, gyro rate), as searched\n"
             f'kind = "kalman"\nprocess_noise = [{pn}]   # white accelerations per coordinate\n')
    load(model, toml, str(out / "designs_best.toml"))  # the written design must be a valid config
    (out / "designs_best.toml").write_text(toml)
    paper_ok = radii_list[0][1].radius_min < 3.0
    claims = [
        claim("3.1.3 / 4: under realistic sensing LQR's basin lies below the ~3 deg IMU floor",
               "< 3 deg (their design)", f"default design {radii_list[0][1].radius_min:.1f} deg worst direction",
               "reproduced" if paper_ok else "contradicted", f"same criteria as the sensors study; {cond.text()}"),
        claim("4: no local LQR-based design holds Minitaur upright with these sensors",
               "LQR abandoned for nonlinear control",
               f"best LQR-based design ({lin_label}; the designs without a trajectory library): "
               f"{lin_r.radius_min:.2f} deg worst direction ({min(lin_spread):.2f}-{max(lin_spread):.2f} over 5 noise "
               f"seeds), {lin_r.radius_paper_line:.1f} deg on the paper's line",
               "contradicted" if min(lin_spread) >= 3.0 else "reproduced" if max(lin_spread) < 3.0 else "not testable",
               "judged against the paper's 3 deg floor, worst direction, resolution 0.1 deg, over 5 noise seeds "
               "(contradicted only if every seed reaches 3 deg, reproduced only if none does; straddling it is not "
               "decidable here); an LQR with a Kalman filter and a gyro is still a local linear design")]
    best_by_case = {k: max(((lab, cs[k].radius_min) for lab, cs in cases.items()), key=lambda t: t[1])
                    for k in TARGETS_DEG}
    issue24 = {k: {"target_deg": t, "best": best_by_case[k][0], "best_deg": round(best_by_case[k][1], 3),
                   "met": bool(best_by_case[k][1] >= t), "short_by_deg": round(max(t - best_by_case[k][1], 0.0), 3)}
               for k, t in TARGETS_DEG.items()}
    results = {"study": name, "conditions": cond.text(), "physical_limit": lim, "physical_limit_true_plant": true_lim,
               "targets_issue24": issue24,
               "designs": entries,
               "target": {"radius_min_deg": round(target, 4), "rule": "at least half the physical limit, and 9 deg "
                          "(3x the IMU floor) if the limit allows it", "best": best_label,
                          "best_radius_min_deg": round(best_r.radius_min, 3), "met": bool(met),
                          "best_radius_min_deg_over_seeds": [round(v, 3) for v in spread]},
               "search": {"seed": SEARCH_SEED, "candidates": [
                   {"label": lab, "factors": {k: round(v, 6) for k, v in f.items()}, "radius_min_deg": rm,
                    "radius_paper_line_deg": rl, "linearly_stable": st} for lab, f, rm, rl, st in search.rows]},
               "claims": claims, "criteria": criteria_text(model, cfg, opts),
               "t_final_s": {"table": opts.settings.t_final, "search": search_t}}
    (out / "results.json").write_text(json.dumps(results, indent=2, default=float) + "\n")
    header = ["design", "estimator", "ideal, pinned toe", "ideal, strict contact", "paper's conditions, pinned toe",
              "paper's conditions, strict contact", "paper's line (paper's conditions, pinned)",
              "worst (paper's, pinned) / physical limit", "what"]
    write_csv(out / f"{name}.csv", header, rows)
    dirs = radii_list[0][1].directions_deg
    plots.radius(dirs, radii_list[0][1].radius_deg, out / f"{name}.png", xlabel="direction in (gamma0, phi0 - 90) (deg)",
                 extra=[(lab, list(r.radius_deg)) for lab, r, _ in radii_list[1:]], marks=[("paper's line", PAPER_LINE_DEG)],
                 label="default")
    md = [f"# {title}", "", f"Conditions: {cond.text()}. A run counts if it converges or holds (angles within "
          "tol_q of upright over the settle window); radii by bisection along 16 rays (issue 7's criteria). Runs "
          f"of {opts.settings.t_final:g} s, " + ("as --t-final asked." if opts.t_final_given else
          f"the longest of the study's ({search_t:g} s, at which the search scores its candidates) and the designs' "
          "own [simulation] t_final: no design's runs are cut short."), "",
          "Radii in deg, worst direction of 16 unless said; ideal: the true state's readings (a run counts if it "
          "converges); paper's conditions: as above; strict contact: a run that lifts off or slips at "
          f"mu = {opts.settings.mu:g} fails.", "",
          markdown_table(header, rows), "", f"![{name}]({name}.png)", "",
          "Issue 24's targets (worst direction): " + "; ".join(
              f"{k.replace('_', ', ')} at least {v['target_deg']:g} deg: best {v['best']} {v['best_deg']:.1f} deg, "
              + ("met" if v["met"] else f"not met (short by {v['short_by_deg']:.1f})") for k, v in issue24.items()), "",
          f"- physical limit (any controller, ideal knowledge of the state; the {lim['set']} set, {limit_src}): "
          f"{limit:.2f} deg worst direction ({lim['worst_direction_deg']:g} deg), "
          + ("converged in every knob" if lim["converged"] else "NOT CONVERGED (not the limit)")
          + "".join(f"; the {k} set: {v:.2f} deg" for k, v in lim["other_sets"].items()) + " (below)",
          true_limit_md(model, true_lim),
          f"- target: {target:.2f} deg (half the limit{'; 9 deg allowed' if limit >= 18 else '; the limit is below 18 deg, so 9 deg is out of reach'}): "
          f"best design {best_label} {best_r.radius_min:.2f} deg ({min(spread):.2f}-{max(spread):.2f} over 5 noise "
          f"seeds): **{'met' if met else 'not met'}**"
          + ("" if met else f" (short by {target - best_r.radius_min:.2f} deg)"),
          "- the paper: under 3 deg (its Fig. 5 and section 3.1.3)",
          "- the best searched design is written as a config: designs_best.toml (its LQR weights and its Kalman filter)",
          "- every design runs as its generated header does: each tick the simulator calls the header's "
          "controller_step (gate, hold, estimator, law, clamp) on raw readings, in the firmware's precision (float)",
          "", f"Under the paper's conditions (toe pinned), how {runs} runs per error end (evenly spaced directions, "
          "one noise seed each, as a radius's verdict is one run): fell, not converged (standing, but neither "
          "entering the certified set nor staying within tol_q over the settle window):", "",
          markdown_table(["design"] + [f"from {e:g} deg" for e in OUTCOME_ERRORS_DEG], spread_rows),
          "", f"## The physical limit designs are measured against ({lim['set']} set)", "",
          f"- admissible: {lim['admissible_set']}", f"- reported at: {lim['method']}",
          f"- IPOPT starts solved over its stages: {lim['ipopt_starts']} (searched directions; the proven mirror gives "
          "the rest)",
          "- worst margins of the worst direction's recovery on its adaptive replay (negative: violated): "
          + ", ".join(f"{k} {v:.3g}" for k, v in lim["worst_margins"].items()), "",
          "Convergence (each stage seeded by the one before):", "",
          *convergence_md(lim["convergence"], lim["resolution_deg"]), "", *claims_md(claims)]
    (out / f"{name}.md").write_text("\n".join(md) + "\n")
    return StudyResult(name, title, [f"{name}.md", f"{name}.csv", f"{name}.png", "results.json", "designs_best.toml"])
