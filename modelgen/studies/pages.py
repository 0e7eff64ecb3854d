"""Page writing of the studies: Markdown tables, CSV, the claims judged against the paper.
"""
from __future__ import annotations

import csv
import io
import json
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from modelgen.studies.basin import (CONVERGED_TEXT, N_DIRECTIONS, PAPER_LINE_DEG, RESOLUTION_DEG, SCAN_STEP_DEG, Radii,
                                    StudyOptions)


def markdown_table(header, rows) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return "\n".join(out)


_NUMBER = r"(?:-?\d+(?:\.\d+)?(?:[eE][+-]?\d+)?|null|NaN|-?Infinity)"
_NUMBER_LIST = re.compile(r"\[\s*(" + _NUMBER + r"(?:,\s*" + _NUMBER + r")*)\s*\]")


def json_text(obj) -> str:
    """``obj`` as JSON indented by 2, each innermost list of numbers on one line (a recovery's
    torques are hundreds of them)."""
    text = json.dumps(obj, indent=2, default=float)
    return _NUMBER_LIST.sub(lambda m: "[" + re.sub(r",\s+", ", ", m.group(1)) + "]", text) + "\n"


def write_csv(path: Path, header, rows):
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    path.write_text(buf.getvalue())


def ic_text(e):
    return "none" if e is None else f"({e:g}, {90 - e:g})"


def pair_text(p):
    return "none" if p is None else f"({p[0]:g}, {p[1]:g})"


def preamble(cfg, opts: StudyOptions, model) -> str:
    s = opts.settings
    tol_q, fall_q = s.criteria(model, cfg)
    return "\n".join([
        f"- controller: `{cfg.source}` ({cfg.gains} gains, {cfg.scalar} firmware header in the loop at "
        f"{cfg.rate_hz:g} Hz); weights {cfg.weights_rule}",
        f"- Q = diag({', '.join(f'{v:g}' for v in np.diag(cfg.Q))}), R = diag({', '.join(f'{v:g}' for v in np.diag(cfg.R))})",
        f"- simulation: up to {s.t_final:g} s, RK4 with {s.substeps} substeps per period; {CONVERGED_TEXT} "
        f"(the run stops once decided); holds = angles within {tol_q} rad of upright over the last "
        f"{s.settle_time:g} s without converging; fell = |q - q_eq| > {fall_q}",
        f"- basin grid: {opts.grid} x {opts.grid} over +-{opts.span:g} deg of (gamma0, phi0 - 90) (a picture); "
        f"diagonal (e, 90 - e) in 1 deg steps to {opts.diagonal_max:g} deg; seed {opts.seed}",
        f"- radii: {criteria_text(model, cfg, opts)['radius']}; a linearly unstable loop (closed-loop spectral radius >= 1) "
        "has radius 0 whatever a finite simulation shows",
        "- the paper's line (e, 90 - e) keeps the COM over the toe (delta = L/2); off it the hip torque saturates "
        "within a few degrees, so the worst-direction radius is far smaller than the paper-line one",
    ])


def criteria_text(model, cfg, opts: StudyOptions) -> dict:
    st = opts.settings
    tol_q, fall_q = st.criteria(model, cfg)
    return {"converged": CONVERGED_TEXT + f", decided within {st.t_final:g} s",
            "holds": f"not converged, angles within {list(tol_q)} rad of upright over the last {st.settle_time:g} s",
            "fell": f"|q - q_eq| > {list(fall_q)}, out of the leg's reach, or non-finite",
            "radius": f"bisection along {N_DIRECTIONS} rays in (gamma0, phi0 - 90) from a {SCAN_STEP_DEG:g} deg scan, "
                      f"resolution {RESOLUTION_DEG:g} deg; the paper's line (e, 90 - e) is the {PAPER_LINE_DEG:g} deg ray",
            "linearly_stable": "spectral radius < 1 of the sampled loop (true plant linearized at the closed loop's "
                               "equilibrium, zero-order hold, the gains in use, the firmware's view through the "
                               "nominal 5-bar, ideal rates); unstable -> radius 0",
            "map": f"{opts.grid} x {opts.grid} grid over +-{opts.span:g} deg (a picture; its area is the converging "
                   "fraction)"}


VERDICTS = ("reproduced", "not reproduced", "contradicted", "not testable")


def claim(claim, paper, ours, verdict, reason) -> dict:
    assert verdict in VERDICTS, verdict
    return {"claim": claim, "paper": paper, "ours": ours, "verdict": verdict, "reason": reason}


def claims_md(claims: list) -> list:
    rows = [[c["claim"], c["paper"], c["ours"], f"**{c['verdict']}**", c["reason"]] for c in claims]
    return ["## The paper's claims, judged", "",
            markdown_table(["claim", "paper", "ours", "verdict", "reason"], rows), ""]


def line_claim(what, e, paper_ic, r: "Radii") -> dict:
    """A claim that (gamma0, phi0) = paper_ic converges (or, None, that nothing does)."""
    ours = r.radius_paper_line
    if paper_ic is None:
        if ours == 0 and r.radius_min == 0:
            return claim(f"{what} {e:g} %: nothing converges", "none", "radius 0", "reproduced",
                          "no initial error converges along any ray")
        return claim(f"{what} {e:g} %: nothing converges", "none", f"paper-line radius {ours:.1f} deg, worst "
                      f"{r.radius_min:.1f} deg", "contradicted",
                      "the loop is linearly stable on the perturbed plant and converges from errors up to these radii")
    g0 = paper_ic[0]
    text = f"{what} {e:g} %: converges from ({g0:g}, {paper_ic[1]:g}) deg"
    if not r.linearly_stable:
        return claim(text, f"({g0:g}, {paper_ic[1]:g})", "no basin: linearly unstable", "contradicted",
                      f"on this plant our sampled loop has spectral radius {r.spectral_radius:.4f} >= 1 (the "
                      "firmware reads and drives the leg through the nominal 5-bar)")
    if ours + RESOLUTION_DEG >= g0:
        return claim(text, f"({g0:g}, {paper_ic[1]:g})", f"paper-line radius {ours:.1f} deg", "reproduced",
                      "our basin along the paper's line reaches that far")
    return claim(text, f"({g0:g}, {paper_ic[1]:g})", f"paper-line radius {ours:.1f} deg", "not reproduced",
                  "the paper gives no Q, R or K; our Bryson weights give a smaller basin along its line "
                  f"(and {r.radius_min:.1f} deg in the worst direction)")


def write_results(out: Path, name: str, model, cfg, opts, cases: list, claims: list = ()) -> str:
    (out / f"{name}.json").write_text(json.dumps({"study": name, "criteria": criteria_text(model, cfg, opts), "cases": cases,
                                                  "claims": list(claims)}, indent=2) + "\n")
    return f"{name}.json"


def radius_cells(r: Radii) -> list:
    stable = "yes" if r.linearly_stable else f"no (spectral radius {r.spectral_radius:.6f})"
    return [f"{r.radius_min:.1f}", f"{r.radius_paper_line:.1f}", stable]


RADIUS_HEADER = [f"radius, worst direction (deg, +-{RESOLUTION_DEG:g})", "radius on the paper's line (deg)",
                 "linearly stable"]


@dataclass
class StudyResult:
    name: str
    title: str
    files: list
