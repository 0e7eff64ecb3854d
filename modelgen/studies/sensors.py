"""The sensor study (paper 3.1.3): encoders' useful bits, IMU error and the estimators, with
ensembles over noise seeds and Wilson intervals.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from modelgen.sim import OUTCOMES, run_many
from modelgen.spec import paper_sensors
from modelgen.studies import plots
from modelgen.studies.basin import basin_map, diagonal, radii, seeds_for, x0_grid
from modelgen.studies.pages import (RADIUS_HEADER, StudyResult, claim, claims_md, ic_text, markdown_table, preamble,
                                    radius_cells, write_csv, write_results)

ENSEMBLE = 40                      # seeds per initial error in a noisy case
ENSEMBLE_ERRORS_DEG = (0.0, 0.5, 1.0, 2.0)


def wilson(k: int, n: int, z: float = 1.96) -> tuple:
    """95 % Wilson score interval of a binomial proportion k / n."""
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def ensemble(model, cfg, opts, settings, direction_deg: float, errors_deg=ENSEMBLE_ERRORS_DEG,
             n: int = ENSEMBLE, accept=("converged", "holds")) -> list:
    """Probability that a run from each initial error along a ray ends in ``accept``, over n
    noise seeds, with its 95 % Wilson interval: [(error, k, n, p, lo, hi)]."""
    prog = opts.program(model, cfg, settings=settings)
    a = np.radians(direction_deg)
    errs = np.repeat(np.asarray(errors_deg, float), n)
    X = x0_grid(model, cfg, errs * np.cos(a), errs * np.sin(a))
    out, _ = run_many(prog, X, seeds_for(opts.seed + 3, len(X)), opts.executor, progress=opts.progress)
    ok = np.isin(out, [OUTCOMES.index(o) for o in accept]).reshape(len(errors_deg), n)
    return [(float(e), int(k), n, k / n, *wilson(int(k), n)) for e, k in zip(errors_deg, ok.sum(axis=1))]


def study_sensors(model, cfg, opts, out):
    name, title = "sensors", "Sensor study: quantized encoders and IMU noise"
    cases = [
        ("ideal sensors (exact readings through the controller step)", dataclasses.replace(opts.settings)),
        ("encoders 12 bit, 10 useful (idealised: true rates)", dataclasses.replace(opts.settings, sensors=dataclasses.replace(
            paper_sensors(10), imu_noise_rms=0.0, idealised=True, velocity_filter_tau=-1.0))),
        ("encoders 12 bit, 9 useful (idealised: true rates)", dataclasses.replace(opts.settings, sensors=dataclasses.replace(
            paper_sensors(9), imu_noise_rms=0.0, idealised=True, velocity_filter_tau=-1.0))),
        ("IMU noise 0.0723 rad RMS (idealised: true rates)", dataclasses.replace(opts.settings, sensors=dataclasses.replace(
            paper_sensors(9), encoder_bits=0, encoder_useful_bits=0, idealised=True, velocity_filter_tau=-1.0))),
        ("paper's sensors, filtered rates", dataclasses.replace(opts.settings, sensors=paper_sensors(9))),
        # the paper's Fig. 4 is the error of a filtered estimate: correlated, not white; 0.1 s (the period of
        # its 10 Hz motion) is our assumption for the correlation time; its drift is not modelled
        ("paper's sensors, IMU error Gauss-Markov (tau 0.1 s)", dataclasses.replace(
            opts.settings, sensors=dataclasses.replace(paper_sensors(9), imu_tau=0.1))),
    ]
    basins, rows, results_cases = [], [], []
    L1 = cfg.parameters.get("L1", 0.1)
    for label, st in cases:
        b = basin_map(model, cfg, opts, settings=st)
        d = diagonal(model, cfg, opts, settings=st)
        r = radii(model, cfg, opts, settings=st)
        rh = radii(model, cfg, opts, settings=st, accept=("converged", "holds"))
        basins.append((label, b))
        sen = st.sensors
        res = f"{1000 * L1 * 2 * np.pi / 2 ** sen.encoder_useful_bits:.2f}" if sen.encoder_bits else "-"
        rows.append([label, res, f"{sen.imu_noise_rms:g}", ic_text(d), *radius_cells(r), f"{rh.radius_min:.1f}",
                     f"{100 * b.fraction():.1f}"])
        results_cases.append({"case": label, **r.as_dict(), "holds_radius_min_deg": round(rh.radius_min, 3),
                              "holds_radius_paper_line_deg": round(rh.radius_paper_line, 3),
                              "map_converging_fraction": round(b.fraction(), 6)})
    header = ["sensors", "l resolution (mm)", "IMU RMS (rad)", "largest converging (gamma0, phi0) deg",
              *RADIUS_HEADER, "converged-or-holds radius, worst direction (deg)", "converging cells (%)"]
    write_csv(out / f"{name}.csv", header, rows)
    # noisy cases: an ensemble of seeds per initial error, along the worst ray of the ideal case
    worst_dir = min(zip(results_cases[0]["radius_by_direction_deg"].values(),
                        (float(k) for k in results_cases[0]["radius_by_direction_deg"])))[1]
    ens_rows = []
    for (label, st), case in zip(cases, results_cases):
        if st.sensors.imu_noise_rms > 0 or st.sensors.encoder_useful_bits < st.sensors.encoder_bits:
            rows_e = ensemble(model, cfg, opts, st, worst_dir)
            case["ensemble"] = {"direction_deg": worst_dir, "accept": ["converged", "holds"], "rows": [
                {"error_deg": e, "successes": k, "seeds": n_, "probability": round(p_, 4),
                 "wilson95": [round(lo, 4), round(hi, 4)]} for e, k, n_, p_, lo, hi in rows_e]}
            ens_rows += [[label, f"{e:g}", f"{k}/{n_}", f"{p_:.2f} [{lo:.2f}, {hi:.2f}]"]
                         for e, k, n_, p_, lo, hi in rows_e]
    ideal, paper_case, markov = results_cases[0], results_cases[-2], results_cases[-1]
    hold = paper_case["holds_radius_min_deg"]
    floor = ("reproduced" if hold < 3.0 else "contradicted",
             f"with noise the state never settles into the convergence set, so the basin here is where the angles "
             f"stay within tol_q of upright (outcome 'holds'), one seed per bisection step; the ensemble table "
             f"gives the probability over {ENSEMBLE} seeds: worst direction {hold:.1f} deg")
    claims = [
        claim("3.1.3: with the paper's sensors the basin lies below the sensor floor (~3 deg)", "< 3 deg",
               f"converged-or-holds radius {hold:.1f} deg worst direction, "
               f"{paper_case['holds_radius_paper_line_deg']:.1f} deg on the paper's line (ideal sensors, converged: "
               f"{ideal['radius_min_deg']:.1f} / {ideal['radius_paper_line_deg']:.1f} deg)", *floor),
        claim("3.1.3: IMU pitch error 0.0723 rad RMS", "Kalman-filtered estimate at 10 Hz motion, with drift",
               f"white noise at 1 kHz: holds radius {paper_case['holds_radius_min_deg']:.1f} deg; Gauss-Markov with "
               f"0.1 s correlation: {markov['holds_radius_min_deg']:.1f} deg", "not testable",
               "the paper's number is a measured error of its estimator; we can only model it (two models shown; "
               "the correlation time and the drift are our assumptions, the drift is left out)"),
        claim("4: LQR cannot hold Minitaur upright on its hind legs", "not viable",
               f"paper's sensors: holds from up to {hold:.1f} deg (worst direction); ideal sensors: converges from "
               f"{ideal['radius_min_deg']:.1f} deg", "not testable",
               "'cannot hold' depends on the sensor and IMU models (white noise here, the paper's is a filtered "
               "estimate); with ideal sensors our LQR holds a basin of these radii"),
    ]
    results = write_results(out, name, model, cfg, opts, results_cases, claims)
    plots.basins(basins, title, out / f"{name}.png")
    md = [f"# {title}", "", preamble(cfg, opts, model), "",
          "Paper 3.1.3: 9 useful encoder bits give a worst-case l resolution of 0.6 to 1.2 mm; the IMU pitch "
          "error is 0.0723 rad RMS at 10 Hz motion; filter lag limits derivative gains to about 10.", "",
          markdown_table(header, rows), "", f"![{name}]({name}.png)", "", f"## Noisy cases: probability over {ENSEMBLE} seeds (ray {worst_dir:g} deg, the ideal case's worst)", "",
          markdown_table(["sensors", "initial error (deg)", "converged or holds", "probability [95 % Wilson]"],
                          ens_rows), "", *claims_md(claims)]
    (out / f"{name}.md").write_text("\n".join(md))
    return StudyResult(name, title, [f"{name}.md", f"{name}.csv", f"{name}.png", results])
