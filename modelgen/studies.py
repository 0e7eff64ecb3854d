"""The paper's robustness studies (section 3), done systematically as basin maps.

A basin map is a grid over the initial errors (gamma0, phi0 - pi/2) in degrees, each
cell classified by the outcome of a closed-loop simulation (simulation.py). Every
study writes a Markdown table, a CSV and a PNG figure into a report directory, with
the weights, criteria and seeds stated and the paper's numbers beside ours.
"""
from __future__ import annotations

import csv
import dataclasses
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from modelgen import plots
from modelgen.errors import InputError
from modelgen.simulation import SimSettings, paper_sensors, program, run_many, simulate

PAPER_TABLE1 = {0: (15, 75), 1: (15, 75), 2: (10, 80), 5: None}   # mass error % -> (gamma0, phi0) deg
PAPER_TABLE2 = {0: (15, 75), 1: (15, 75), 3: (12, 78), 5: (5, 85)}  # lower-link error %


@dataclass
class StudyOptions:
    grid: int = 31               # cells per axis of a basin map
    span: float = 20.0           # deg: the map covers [-span, span]^2 of (gamma0, phi0 - pi/2)
    diagonal_max: float = 30.0   # deg: the paper's test line gamma0 = e, phi0 = 90 - e
    seed: int = 2016
    settings: SimSettings = field(default_factory=SimSettings)
    executor: object = None
    progress: object = None
    programs: dict = field(default_factory=dict, repr=False)  # built simulations, reused across a study

    def program(self, model, cfg, plant=None, gains=None, settings=None, plant_model=None):
        settings = settings or self.settings
        key = (id(model), id(cfg), tuple(sorted((plant or {}).items())), gains, settings, id(plant_model))
        if key not in self.programs:  # the value keeps the models and cfg alive, so their ids stay theirs
            self.programs[key] = (model, cfg, plant_model, program(model, cfg, plant, settings, gains, plant_model))
        return self.programs[key][3]

    def check(self):
        if not isinstance(self.grid, int) or self.grid < 2:
            raise InputError(f"study: grid size must be an integer >= 2, got {self.grid!r}")
        if self.grid > 1000:
            raise InputError(f"study: grid size {self.grid} is too large (at most 1000)")
        if not (0 < self.span < 90):
            raise InputError(f"study: span must be in (0, 90) degrees, got {self.span!r}")
        if not (0 < self.diagonal_max < 90):
            raise InputError("study: diagonal_max must be in (0, 90) degrees")


def seeds_for(base: int, n: int) -> np.ndarray:
    return np.random.SeedSequence(base).generate_state(n, dtype=np.uint64)


@dataclass
class Basin:
    gamma0: np.ndarray     # deg, axis
    dphi0: np.ndarray      # deg, axis (phi0 - 90)
    outcome: np.ndarray    # (len(dphi0), len(gamma0)) int
    metrics: np.ndarray

    @property
    def converged(self):
        return self.outcome == 0

    def radius(self) -> float:
        """Largest r (deg) such that every cell within distance r of the origin converged."""
        G, P = np.meshgrid(self.gamma0, self.dphi0)
        r = np.hypot(G, P)
        bad = r[~self.converged]
        return float(bad.min()) if bad.size else float(r.max())

    def fraction(self) -> float:
        return float(self.converged.mean())


CONVERGED_TEXT = ("converged = the state stays for the settle window inside the level set V = dx' P dx <= "
                  "0.25 c around the closed loop's equilibrium on the true plant (P: Lyapunov matrix of the "
                  "sampled linear loop; c: the largest level where the linear law is inside the input and motor "
                  "limits); a linearly unstable loop never converges")
N_DIRECTIONS = 16          # rays in the (gamma0, phi0 - 90) plane, every 22.5 deg
RESOLUTION_DEG = 0.1       # bisection stops when the bracket is this narrow
SCAN_STEP_DEG = 1.0        # the coarse scan that brackets the first failure along each ray
PAPER_LINE_DEG = 315.0     # direction of the paper's test line (gamma0, phi0) = (e, 90 - e)


@dataclass
class Radii:
    """Basin radius along rays from upright, found by bisection (grid-free). Along each ray,
    ``radius_deg`` is the largest tested r with every scanned r' <= r converging; the first
    failure lies within ``resolution_deg`` above it (failures thinner than SCAN_STEP_DEG
    between scan points can be missed). A linearly unstable closed loop has radius 0."""
    directions_deg: list
    radius_deg: list
    resolution_deg: float
    r_max_deg: float
    linearly_stable: bool
    spectral_radius: float

    @property
    def radius_min(self) -> float:
        return float(min(self.radius_deg))

    @property
    def radius_paper_line(self) -> float:
        return float(self.radius_deg[self.directions_deg.index(PAPER_LINE_DEG)])

    def as_dict(self) -> dict:
        return {"radius_min_deg": round(self.radius_min, 3), "radius_paper_line_deg": round(self.radius_paper_line, 3),
                "radius_by_direction_deg": {f"{a:g}": round(r, 3) for a, r in zip(self.directions_deg, self.radius_deg)},
                "resolution_deg": self.resolution_deg, "r_max_deg": self.r_max_deg,
                "linearly_stable": self.linearly_stable, "spectral_radius": round(self.spectral_radius, 9)}


def closed_loop_spectral_radius(model, cfg, plant=None, gains=None, opts: "StudyOptions | None" = None) -> float:
    """Spectral radius of the sampled loop as the simulation closes it: the true plant
    (``plant`` parameters) linearized at the closed loop's equilibrium, zero-order hold, the
    gains in use (or the capped ones), the firmware's view through the nominal 5-bar
    (simulation.certificate, computed once per simulation program). >= 1 (or no equilibrium):
    linearly unstable, no basin."""
    prog = (opts or StudyOptions()).program(model, cfg, plant, gains)
    rho = prog.spectral_radius
    return float(rho) if np.isfinite(rho) else float("inf")


def radii(model, cfg, opts: "StudyOptions", plant=None, gains=None, settings=None, l0_error=0.0,
          r_max: float = 45.0, accept=("converged",), plant_model=None) -> Radii:
    """Basin radius along N_DIRECTIONS rays (the paper's line among them) to RESOLUTION_DEG;
    a run succeeds if its outcome is in ``accept`` (with noisy sensors: also "holds")."""
    from modelgen.simulation import OUTCOMES
    codes = [OUTCOMES.index(a) for a in accept]
    angles = [float(a) for a in np.arange(N_DIRECTIONS) * 360.0 / N_DIRECTIONS]
    prog = opts.program(model, cfg, plant, gains, settings, plant_model)
    rho = float(prog.spectral_radius) if np.isfinite(prog.spectral_radius) else float("inf")
    if not rho < 1.0 and "holds" not in accept:
        return Radii(angles, [0.0] * len(angles), RESOLUTION_DEG, r_max, False, rho)
    c, s_ = np.cos(np.radians(angles)), np.sin(np.radians(angles))

    def converges(r):  # r: one radius per direction
        X = x0_grid(model, cfg, r * c, r * s_, l0_error)
        out, _ = run_many(prog, X, seeds_for(opts.seed + 2, len(X)), opts.executor, progress=opts.progress)
        return np.isin(out, codes)

    # coarse scan: the first failing scan point along each ray brackets the boundary
    scan = np.arange(SCAN_STEP_DEG, r_max + SCAN_STEP_DEG / 2, SCAN_STEP_DEG)
    ok = np.array([converges(np.full(len(angles), r)) for r in scan])      # (len(scan), directions)
    lo, hi = np.zeros(len(angles)), np.full(len(angles), np.inf)
    for j in range(len(angles)):
        fails = np.flatnonzero(~ok[:, j])
        if fails.size:
            hi[j] = scan[fails[0]]
            lo[j] = scan[fails[0] - 1] if fails[0] > 0 else 0.0
        else:
            lo[j] = hi[j] = r_max
    active = hi - lo > RESOLUTION_DEG
    while np.any(active):
        mid = np.where(active, (lo + hi) / 2, lo)
        good = converges(np.maximum(mid, 1e-9))
        lo = np.where(active & good, mid, lo)
        hi = np.where(active & ~good, mid, hi)
        active = hi - lo > RESOLUTION_DEG
    return Radii(angles, [float(v) for v in lo], RESOLUTION_DEG, r_max, bool(rho < 1.0), rho)


def x0_grid(model, cfg, gamma0_deg, dphi0_deg, l0_error=0.0):
    """Initial states of the stance model: leg at delta (+ error), zero velocities, leg
    angle and pitch errors in degrees (coordinates named by the model's extras)."""
    from modelgen.linearization import equilibrium_values
    x_eq, _ = equilibrium_values(model, cfg.parameters)
    names = [q.name for q in model.coordinates]
    X = np.tile(x_eq, (len(gamma0_deg), 1))
    X[:, names.index(model.extras["leg_length"])] += l0_error
    X[:, names.index(model.extras["leg_angle"])] += np.radians(gamma0_deg)
    X[:, names.index(model.extras["pitch"])] += np.radians(dphi0_deg)
    return X


def basin_map(model, cfg, opts: StudyOptions, plant=None, gains=None, l0_error=0.0, settings=None) -> Basin:
    prog = opts.program(model, cfg, plant, gains, settings)
    axis = np.linspace(-opts.span, opts.span, opts.grid)
    G, P = np.meshgrid(axis, axis)
    X = x0_grid(model, cfg, G.ravel(), P.ravel(), l0_error)
    out, met = run_many(prog, X, seeds_for(opts.seed, len(X)), opts.executor, progress=opts.progress)
    return Basin(axis, axis, out.reshape(G.shape), met.reshape(G.shape + (-1,)))


def diagonal(model, cfg, opts: StudyOptions, plant=None, gains=None, settings=None, step=1.0):
    """The paper's test line (gamma0, phi0) = (e, 90 - e): the largest e (deg) with every
    e' <= e converging, or None if even the smallest fails."""
    prog = opts.program(model, cfg, plant, gains, settings)
    es = np.arange(step, opts.diagonal_max + step / 2, step)
    X = x0_grid(model, cfg, es, -es)
    out, _ = run_many(prog, X, seeds_for(opts.seed + 1, len(X)), opts.executor, progress=opts.progress)
    ok = out == 0
    if not ok[0]:
        return None
    last = np.argmin(ok) - 1 if not ok.all() else len(es) - 1
    return float(es[last])


# ---------------------------------------------------------------- outputs

def _markdown_table(header, rows) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return "\n".join(out)


def _write_csv(path: Path, header, rows):
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    path.write_text(buf.getvalue())


def _ic(e):
    return "none" if e is None else f"({e:g}, {90 - e:g})"


def _pair(p):
    return "none" if p is None else f"({p[0]:g}, {p[1]:g})"


def _preamble(cfg, opts: StudyOptions, model) -> str:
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
        f"- radii: {_criteria(model, cfg, opts)['radius']}; a linearly unstable loop (closed-loop spectral radius >= 1) "
        "has radius 0 whatever a finite simulation shows",
        "- the paper's line (e, 90 - e) keeps the COM over the toe (delta = L/2); off it the hip torque saturates "
        "within a few degrees, so the worst-direction radius is far smaller than the paper-line one",
    ])


def _criteria(model, cfg, opts: StudyOptions) -> dict:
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


def _claim(claim, paper, ours, verdict, reason) -> dict:
    assert verdict in VERDICTS, verdict
    return {"claim": claim, "paper": paper, "ours": ours, "verdict": verdict, "reason": reason}


def _claims_md(claims: list) -> list:
    rows = [[c["claim"], c["paper"], c["ours"], f"**{c['verdict']}**", c["reason"]] for c in claims]
    return ["## The paper's claims, judged", "",
            _markdown_table(["claim", "paper", "ours", "verdict", "reason"], rows), ""]


def _line_claim(what, e, paper_ic, r: "Radii") -> dict:
    """A claim that (gamma0, phi0) = paper_ic converges (or, None, that nothing does)."""
    ours = r.radius_paper_line
    if paper_ic is None:
        if ours == 0 and r.radius_min == 0:
            return _claim(f"{what} {e:g} %: nothing converges", "none", "radius 0", "reproduced",
                          "no initial error converges along any ray")
        return _claim(f"{what} {e:g} %: nothing converges", "none", f"paper-line radius {ours:.1f} deg, worst "
                      f"{r.radius_min:.1f} deg", "contradicted",
                      "the loop is linearly stable on the perturbed plant and converges from errors up to these radii")
    g0 = paper_ic[0]
    claim = f"{what} {e:g} %: converges from ({g0:g}, {paper_ic[1]:g}) deg"
    if not r.linearly_stable:
        return _claim(claim, f"({g0:g}, {paper_ic[1]:g})", "no basin: linearly unstable", "contradicted",
                      f"on this plant our sampled loop has spectral radius {r.spectral_radius:.4f} >= 1 (the "
                      "firmware reads and drives the leg through the nominal 5-bar)")
    if ours + RESOLUTION_DEG >= g0:
        return _claim(claim, f"({g0:g}, {paper_ic[1]:g})", f"paper-line radius {ours:.1f} deg", "reproduced",
                      "our basin along the paper's line reaches that far")
    return _claim(claim, f"({g0:g}, {paper_ic[1]:g})", f"paper-line radius {ours:.1f} deg", "not reproduced",
                  "the paper gives no Q, R or K; our Bryson weights give a smaller basin along its line "
                  f"(and {r.radius_min:.1f} deg in the worst direction)")


def _write_results(out: Path, name: str, model, cfg, opts, cases: list, claims: list = ()) -> str:
    import json
    (out / f"{name}.json").write_text(json.dumps({"study": name, "criteria": _criteria(model, cfg, opts), "cases": cases,
                                                  "claims": list(claims)}, indent=2) + "\n")
    return f"{name}.json"


def _radius_cells(r: Radii) -> list:
    stable = "yes" if r.linearly_stable else f"no (spectral radius {r.spectral_radius:.6f})"
    return [f"{r.radius_min:.1f}", f"{r.radius_paper_line:.1f}", stable]


RADIUS_HEADER = [f"radius, worst direction (deg, +-{RESOLUTION_DEG:g})", "radius on the paper's line (deg)",
                 "linearly stable"]


@dataclass
class StudyResult:
    name: str
    title: str
    files: list


def _error_table_study(name, title, model, cfg, opts, out: Path, errors, perturb, paper, what):
    rows, basins, cases, claims = [], [], [], []
    for e in errors:
        plant = perturb(e)
        b = basin_map(model, cfg, opts, plant)
        d = diagonal(model, cfg, opts, plant)
        r = radii(model, cfg, opts, plant)
        if e in paper:
            claims.append(_line_claim(what, e, paper[e], r))
        basins.append((f"{what} {e:g}%", b))
        rows.append([f"{e:g}", _ic(d), _pair(paper[e]) if e in paper else "-", *_radius_cells(r),
                     f"{100 * b.fraction():.1f}"])
        cases.append({"case": f"{what} {e:g} %", "plant": plant, **r.as_dict(), "map_converging_fraction":
                      round(b.fraction(), 6), "paper": paper.get(e)})
    header = [f"{what} (%)", "largest converging (gamma0, phi0) deg, ours", "paper", *RADIUS_HEADER,
              "converging cells (%)"]
    _write_csv(out / f"{name}.csv", header, rows)
    results = _write_results(out, name, model, cfg, opts, cases, claims)
    plots.basins(basins, title, out / f"{name}.png")
    md = [f"# {title}", "", _preamble(cfg, opts, model), "", _markdown_table(header, rows), "",
          f"![{name}]({name}.png)", "", *_claims_md(claims)]
    (out / f"{name}.md").write_text("\n".join(md))
    return StudyResult(name, title, [f"{name}.md", f"{name}.csv", f"{name}.png", results])


def study_table1(model, cfg, opts, out):
    m = cfg.parameters["m"]
    return _error_table_study("table1_mass_error", "Table 1: basin of attraction vs mass error", model, cfg, opts,
                              out, [0, 1, 2, 5], lambda e: {"m": m * (1 + e / 100)}, PAPER_TABLE1, "mass error")


def study_table2(model, cfg, opts, out):
    L2 = cfg.parameters["L2"]
    return _error_table_study("table2_leg_error", "Table 2: basin of attraction vs lower-link length error", model,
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
        radius_rows.append([f"{le:g}", *_radius_cells(r)])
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
    claims = [_claim("1.2 mm of l(0) error shrinks the basin below a 3 deg ball", "< 3 deg",
                     f"worst-direction radius {r0.radius_min:.1f} deg (0 mm), {r12.radius_min:.1f} deg (1.2 mm); "
                     f"paper line {r0.radius_paper_line:.1f} / {r12.radius_paper_line:.1f} deg", verdict, reason)]
    results = _write_results(out, name, model, cfg, opts, cases, claims)
    header = ["l(0) error (cm)", "(gamma0, phi0) error (deg)", "outcome", "t_end (s)"]
    rheader = ["l(0) error (cm)", *RADIUS_HEADER]
    _write_csv(out / f"{name}.csv", header, rows)
    _write_csv(out / f"{name}_radius.csv", rheader, radius_rows)
    md = [f"# {title}", "", _preamble(cfg, opts, model), "",
          "Paper: with 1.2 mm of l(0) error the basin in (gamma, phi) is smaller than a ball of radius 3 deg "
          "(about the IMU error).", "", _markdown_table(header, rows), "", f"![{name}]({name}.png)", "",
          "## Basin radius vs l(0) error (beyond the paper)", "", _markdown_table(rheader, radius_rows), "",
          f"![{name} radius]({name}_radius.png)", "", *_claims_md(claims)]
    (out / f"{name}.md").write_text("\n".join(md))
    return StudyResult(name, title, [f"{name}.md", f"{name}.csv", f"{name}.png", f"{name}_radius.csv",
                                     f"{name}_radius.png", results])


def weights_for_the_cap(model, cfg, scales=tuple(10.0 ** k for k in range(0, 9))) -> list:
    """The paper's footnote: lower derivative gains "by adjustment of the LQR cost structure".
    Scale R by each factor and record the largest gain on the capped rates (and the loop's
    spectral radius); as R grows the gains tend to the minimum-energy stabilizer's."""
    from modelgen.build import design_for
    cols = [len(model.coordinates) + i for i in (cfg.derivative_cap_coordinates or range(len(model.coordinates)))]
    rows = []
    for sc in scales:
        d, _, _ = design_for(model, dataclasses.replace(cfg, R=cfg.R * sc))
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
        rows.append([label, _ic(d) if r.linearly_stable else "none (linearly unstable)", *_radius_cells(r),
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
    claims = [_claim("with reduced derivative gains a basin still exists, much smaller", "smaller basin",
                     f"worst-direction radius {capped.radius_min:.1f} deg, linearly "
                     f"{'stable' if capped.linearly_stable else 'unstable'}", verdict, reason)]
    weights = weights_for_the_cap(model, cfg)
    reach = [w for w in weights if w[1] <= cfg.derivative_gain_cap]
    wrows = [[f"{sc:g}", f"{g:.2f}", f"{rho:.6f}"] for sc, g, rho in weights]
    claims.append(_claim("footnote: lower derivative gains can be reached through the LQR cost", f"gains <= "
                         f"{cfg.derivative_gain_cap:g}", f"largest capped-rate gain {weights[-1][1]:.1f} at R x "
                         f"{weights[-1][0]:g}", "reproduced" if reach else "not reproduced",
                         f"R x {reach[0][0]:g} brings them under the cap" if reach else
                         "scaling R lowers them only to the minimum-energy stabilizer's gains, which stay above the "
                         "cap (other Q structures are not searched)"))
    header = ["gains", "largest converging (gamma0, phi0) deg", *RADIUS_HEADER, "converging cells (%)",
              f"outcome from (4, -4) deg in {opts.settings.t_final:g} s"]
    _write_csv(out / f"{name}.csv", header, rows)
    results = _write_results(out, name, model, cfg, opts, cases, claims)
    plots.basins(basins, title, out / f"{name}.png")
    plots.series(series, title + ": from (gamma0, phi0 - 90) = (4, -4) deg", out / f"{name}_series.png")
    md = [f"# {title}", "", _preamble(cfg, opts, model), "",
          "Paper: with reduced gains a basin still exists but is much smaller.", "",
          _markdown_table(header, rows), "", f"![{name}]({name}.png)", "", f"![{name} series]({name}_series.png)", "",
          "## Lower gains through the weights (R scaled)", "",
          _markdown_table(["R scale", "largest gain on the capped rates", "discrete spectral radius"], wrows), "",
          *_claims_md(claims)]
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
    _write_csv(out / f"{name}.csv", header, rows)
    plots.series(series, title + ": from (4, -4) deg", out / f"{name}.png", grf=True)
    # contact as an outcome: the basin with the toe pinned, and with liftoff and slip as failures
    cases, contact_rows = [], []
    for mode, st in (("pinned toe", dataclasses.replace(opts.settings, strict_contact=False)),
                     (f"strict: liftoff or slip (mu = {opts.settings.mu:g}) fails",
                      dataclasses.replace(opts.settings, strict_contact=True))):
        r = radii(model, cfg, opts, settings=st)
        contact_rows.append([mode, *_radius_cells(r)])
        cases.append({"case": mode, "mu": opts.settings.mu, **r.as_dict()})
    reduced = [row for row in rows if row[0] == "reduced"]
    if not reduced:
        claims = [_claim("reduced gains lift the toe off", "liftoff", "no reduced gains configured", "not testable",
                         "the config has no lqr.derivative_gain_cap")]
    elif reduced[0][3] != "none":
        claims = [_claim("reduced gains lift the toe off", "liftoff", f"liftoff at {reduced[0][3]} s", "reproduced",
                         "the normal force crosses zero from (4, -4) deg")]
    else:
        claims = [_claim("reduced gains lift the toe off", "liftoff",
                         f"no liftoff in {opts.settings.t_final:g} s, min normal force {reduced[0][2]} N", "not reproduced",
                         "our capped loop is linearly unstable but diverges slowly (spectral radius just above 1): it "
                         "falls without a normal-force excursion within the horizon")]
    strict, pinned = cases[1], cases[0]
    claims.append(_claim("the pinned-toe model holds (no slip, no liftoff) for the stabilised stance", "assumed",
                         f"worst-direction radius {pinned['radius_min_deg']:.1f} deg pinned, "
                         f"{strict['radius_min_deg']:.1f} deg with slip at mu = {opts.settings.mu:g}",
                         "not reproduced" if strict["radius_min_deg"] < pinned["radius_min_deg"] else "reproduced",
                         "the hip torque saturates at t = 0 off the paper's line and the toe's friction ratio "
                         "exceeds mu: counting slip as failure shrinks the basin"))
    results = _write_results(out, name, model, cfg, opts, cases, claims)
    md = [f"# {title}", "", _preamble(cfg, opts, model), "",
          "Paper: with reduced gains the normal component of the ground reaction force crosses zero: the toe "
          "lifts off and the pinned-toe model stops holding.", "", _markdown_table(header, rows), "",
          f"![{name}]({name}.png)", "",
          "## Contact as an outcome (unrestricted gains)", "",
          f"The friction coefficient mu = {opts.settings.mu:g} is an assumption (rubber toe on a hard floor; the "
          "paper states none); slip is |GRF_x| > mu GRF_y at any tick.", "",
          _markdown_table(["contact model", *RADIUS_HEADER], contact_rows), "", *_claims_md(claims)]
    (out / f"{name}.md").write_text("\n".join(md))
    return StudyResult(name, title, [f"{name}.md", f"{name}.csv", f"{name}.png", results])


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
    from modelgen.simulation import OUTCOMES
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
        rows.append([label, res, f"{sen.imu_noise_rms:g}", _ic(d), *_radius_cells(r), f"{rh.radius_min:.1f}",
                     f"{100 * b.fraction():.1f}"])
        results_cases.append({"case": label, **r.as_dict(), "holds_radius_min_deg": round(rh.radius_min, 3),
                              "holds_radius_paper_line_deg": round(rh.radius_paper_line, 3),
                              "map_converging_fraction": round(b.fraction(), 6)})
    header = ["sensors", "l resolution (mm)", "IMU RMS (rad)", "largest converging (gamma0, phi0) deg",
              *RADIUS_HEADER, "converged-or-holds radius, worst direction (deg)", "converging cells (%)"]
    _write_csv(out / f"{name}.csv", header, rows)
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
        _claim("3.1.3: with the paper's sensors the basin lies below the sensor floor (~3 deg)", "< 3 deg",
               f"converged-or-holds radius {hold:.1f} deg worst direction, "
               f"{paper_case['holds_radius_paper_line_deg']:.1f} deg on the paper's line (ideal sensors, converged: "
               f"{ideal['radius_min_deg']:.1f} / {ideal['radius_paper_line_deg']:.1f} deg)", *floor),
        _claim("3.1.3: IMU pitch error 0.0723 rad RMS", "Kalman-filtered estimate at 10 Hz motion, with drift",
               f"white noise at 1 kHz: holds radius {paper_case['holds_radius_min_deg']:.1f} deg; Gauss-Markov with "
               f"0.1 s correlation: {markov['holds_radius_min_deg']:.1f} deg", "not testable",
               "the paper's number is a measured error of its estimator; we can only model it (two models shown; "
               "the correlation time and the drift are our assumptions, the drift is left out)"),
        _claim("4: LQR cannot hold Minitaur upright on its hind legs", "not viable",
               f"paper's sensors: holds from up to {hold:.1f} deg (worst direction); ideal sensors: converges from "
               f"{ideal['radius_min_deg']:.1f} deg", "not testable",
               "'cannot hold' depends on the sensor and IMU models (white noise here, the paper's is a filtered "
               "estimate); with ideal sensors our LQR holds a basin of these radii"),
    ]
    results = _write_results(out, name, model, cfg, opts, results_cases, claims)
    plots.basins(basins, title, out / f"{name}.png")
    md = [f"# {title}", "", _preamble(cfg, opts, model), "",
          "Paper 3.1.3: 9 useful encoder bits give a worst-case l resolution of 0.6 to 1.2 mm; the IMU pitch "
          "error is 0.0723 rad RMS at 10 Hz motion; filter lag limits derivative gains to about 10.", "",
          _markdown_table(header, rows), "", f"![{name}]({name}.png)", "", f"## Noisy cases: probability over {ENSEMBLE} seeds (ray {worst_dir:g} deg, the ideal case's worst)", "",
          _markdown_table(["sensors", "initial error (deg)", "converged or holds", "probability [95 % Wilson]"],
                          ens_rows), "", *_claims_md(claims)]
    (out / f"{name}.md").write_text("\n".join(md))
    return StudyResult(name, title, [f"{name}.md", f"{name}.csv", f"{name}.png", results])


LEGMASS_FRACTIONS = (0.0, 2.0, 4.0, 6.0, 8.0, 10.0, 15.0, 20.0, 25.0, 30.0)  # % of the body mass
LINK_COUNT = 8            # links of the two hind legs (two L1 and two L2 each), equal masses as in the URDF
PAPER_LEG_MASS = 0.15     # kg per leg, paper section 2.2
URDF_LINK_MASS = 0.05     # kg per link, bullet3 minitaur.urdf (../shared/spec/minitaur.md)
LOSS_RESOLUTION = 0.25    # % of the body mass: bisection on the fraction where the upright loop is lost


def _leg_plant(cfg, fraction_pct):
    link = fraction_pct / 100 * cfg.parameters["m"] / LINK_COUNT
    return {"m_u": link, "m_l": link}


def study_legmass(model, cfg, opts, out):
    """The massless-leg assumption (paper 2.2): the design for the massless model run on
    minitaur_legs, whose 5-bar links have mass, from 0 to 30 % of the body mass in the legs."""
    from modelgen import models
    from modelgen.linearization import equilibrium_values
    name, title = "legmass", "Leg mass: the massless design on plants with massive legs"
    plant_model = models.get("minitaur_legs")
    m = cfg.parameters["m"]
    rows, cases, by_f = [], [], {}
    for f in LEGMASS_FRACTIONS:
        plant = _leg_plant(cfg, f)
        r = radii(model, cfg, opts, plant, plant_model=plant_model)
        by_f[f] = r
        u_eq = equilibrium_values(plant_model, {**cfg.parameters, **plant})[1]
        rows.append([f"{f:g}", f"{plant['m_u'] * 1000:.1f}", f"{u_eq[0]:.2f}", *_radius_cells(r)])
        cases.append({"case": f"leg mass {f:g} % of the body", "leg_mass_fraction_pct": f, "plant_model":
                      plant_model.name, "plant": plant, "plant_F_eq_N": round(float(u_eq[0]), 6), **r.as_dict()})

    def upright(f):
        rho = opts.program(model, cfg, _leg_plant(cfg, f), plant_model=plant_model).spectral_radius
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
    r0, rp = by_f[0.0], radii(model, cfg, opts, _leg_plant(cfg, paper_f), plant_model=plant_model)
    ru = radii(model, cfg, opts, _leg_plant(cfg, urdf_f), plant_model=plant_model)
    cases += [{"case": f"paper's leg mass ({PAPER_LEG_MASS:g} kg per leg, {paper_f:g} %)", "leg_mass_fraction_pct":
               paper_f, "plant_model": plant_model.name, "plant": _leg_plant(cfg, paper_f), **rp.as_dict()},
              {"case": f"URDF link masses ({URDF_LINK_MASS:g} kg per link, {urdf_f:g} %)", "leg_mass_fraction_pct":
               urdf_f, "plant_model": plant_model.name, "plant": _leg_plant(cfg, urdf_f), **ru.as_dict()}]
    change = rp.radius_min - r0.radius_min
    negligible = abs(change) <= RESOLUTION_DEG and rp.linearly_stable
    claims = [_claim("the leg mass (about 150 g per leg vs 5 kg body) can be neglected", "negligible",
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
    _write_csv(out / f"{name}.csv", header, rows)
    results = _write_results(out, name, model, cfg, opts, cases, claims)
    plots.radius(list(LEGMASS_FRACTIONS), [by_f[f].radius_min for f in LEGMASS_FRACTIONS], out / f"{name}.png",
                 xlabel="leg mass (% of body mass)", extra=[("paper's line", [by_f[f].radius_paper_line
                                                                             for f in LEGMASS_FRACTIONS])],
                 marks=[("paper 150 g/leg", paper_f), ("URDF links", urdf_f)])
    md = [f"# {title}", "", _preamble(cfg, opts, model), "",
          f"- plant: `{plant_model.name}` (built in): the same stance model with the {LINK_COUNT} links of the two "
          "hind legs as thin rods of equal mass (m_u = m_l, as in bullet3's URDF), their positions from the "
          "5-bar's closed-form kinematics (eq. 3-4); with zero link mass it is the massless model (`modelgen "
          "verify --model minitaur_legs` proves it symbolically)",
          f"- controller: the massless design above (feed-forward F = m g = {m * cfg.parameters['g']:.2f} N, gains "
          "from the massless linearization), unchanged on every plant",
          "", "Paper 2.2: the leg mass and inertia are significantly smaller than the body's and can be neglected "
          f"(each leg about {PAPER_LEG_MASS * 1000:g} g, body about 5 kg).", "",
          _markdown_table(header, rows), "", f"![{name}]({name}.png)", "",
          f"At the paper's leg mass ({paper_f:g} %): worst-direction radius {rp.radius_min:.1f} deg, paper line "
          f"{rp.radius_paper_line:.1f} deg; at the URDF's link masses ({urdf_f:g} %): {ru.radius_min:.1f} / "
          f"{ru.radius_paper_line:.1f} deg.", "",
          f"The massless design's upright closed loop is lost {loss_text}. The plant itself keeps its upright "
          "equilibrium at every leg mass (the links are symmetric about the leg), with the larger F in the table; "
          "the controller's feed-forward does not know it, and the l gain absorbs the difference.", "",
          *_claims_md(claims)]
    (out / f"{name}.md").write_text("\n".join(md))
    return StudyResult(name, title, [f"{name}.md", f"{name}.csv", f"{name}.png", results])


def study_recoverable(model, cfg, opts, out):
    """The physical limit (issue 12): per direction, the largest initial error from which some
    admissible motor-torque history returns the model to the LQR's certified neighbourhood,
    by trajectory optimisation (design.recoverable), beside the default design's basin radius."""
    import json

    from modelgen.design.recoverable import GroundModel, check_recovery, ray_limits, _problem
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
    problem = _problem(model, cfg, kw)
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
    claims = [_claim("Sec. 4: local LQR designs are too fragile for Minitaur's stance; the limit is the design, "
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
               "criteria": _criteria(model, cfg, opts)}
    (out / f"{name}.json").write_text(json.dumps(results, indent=2, default=float) + "\n")
    header = ["direction (deg)", f"recoverable radius (deg, +{resolution:g})", "first error without a recovery (deg)",
              f"default LQR radius (deg, +-{RESOLUTION_DEG:g})", "IPOPT solves", "last status"]
    _write_csv(out / f"{name}.csv", header, rows)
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
          _markdown_table(header, rows), "", f"![{name}]({name}.png)", "",
          f"Worst direction: {r_min:.2f} deg (the default LQR design: {lqr_min:.1f} deg, "
          f"{ratio:.1f}x less); on the paper's line: {rays[angles.index(PAPER_LINE_DEG)].radius_deg:.2f} deg "
          f"(LQR {lqr.radius_paper_line:.1f} deg).", "", *chk, "", *_claims_md(claims)]
    (out / f"{name}.md").write_text("\n".join(md))
    return StudyResult(name, title, [f"{name}.md", f"{name}.csv", f"{name}.png", f"{name}.json"])


SEARCH_SEED = 12         # the weight search's Sobol scramble (designs study): reproducible
SEARCH_N = 256           # Sobol candidates, then REFINE rounds of coordinate refinement
REFINE = 2               # (4 rounds found nothing beyond 2 from the 32-candidate start)


def _recoverable_min(model, cfg, opts, out) -> tuple[float, str]:
    """The physical limit's worst direction: from recoverable.json in ``out`` when it was written
    for this config (reproduce runs that study first), else computed here."""
    import json
    f = out / "recoverable.json"
    if f.exists():
        data = json.loads(f.read_text())
        from modelgen.design.recoverable import GroundModel
        same = (data.get("config_sha256") == cfg.digest and data.get("resolution_deg") == (4.0 if opts.grid < 11 else 0.5)
                and data.get("ground_model") == GroundModel(mu=opts.settings.mu).text(cfg))
        if same:
            return float(data["recoverable_radius_min_deg"]), "recoverable.json"
    study_recoverable(model, cfg, opts, out)
    return float(json.loads(f.read_text())["recoverable_radius_min_deg"]), "recoverable.json (computed here)"


def study_designs(model, cfg, opts, out, extra_configs=()):
    """Issue 12, sections 2-3: designs under the paper's conditions (paper's sensors, 5 % mass,
    1.2 mm l(0) error, motor limits) against the physical limit: the default, the gyro rate,
    LQG (Kalman filter with the gyro), the best of a seeded weight and process-noise search on
    the executor, and any configs given."""
    import json

    from modelgen.design.search import GROUPS, Conditions, bryson_scales, config_text, design_from, score, weight_search
    name, title = "designs", "Designs under the paper's conditions, against the physical limit"
    cond = Conditions()
    limit, limit_src = _recoverable_min(model, cfg, opts, out)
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
                                       f"{n_search} candidates, {refine} refinement rounds)")]
    designs += [(c.source, c, "given") for c in extra_configs]
    rows, entries, radii_list = [], [], []
    for label, c, what in designs:
        r = score(model, c, opts, cond)
        radii_list.append((label, r, c))
        entries.append({"name": label, "config": c.source, "estimator": c.estimator.kind, "description": what,
                        "weights": c.weights_rule, "radius_min_deg": round(r.radius_min, 3),
                        "radius_paper_line_deg": round(r.radius_paper_line, 3), **{"radii": r.as_dict()}})
        rows.append([label, c.estimator.kind, f"{r.radius_min:.1f}", f"{r.radius_paper_line:.1f}",
                     f"{r.radius_min / limit:.2f}" if limit > 0 else "-", what])
    best_label, best_r, best_cfg = max(radii_list, key=lambda lr: lr[1].radius_min)
    # the best of many noisy scores is optimistic (one noise seed per run): the winner again under
    # other seeds, and the claim judged on the spread
    reseeded = [score(model, best_cfg, dataclasses.replace(opts, seed=opts.seed + k),
                      cond).radius_min for k in (1, 2, 3, 4)]
    spread = [best_r.radius_min] + reseeded
    entries[[e["name"] for e in entries].index(best_label)]["radius_min_deg_other_seeds"] = [round(v, 3) for v in reseeded]
    target = max(limit / 2, min(9.0, limit)) if limit >= 18 else limit / 2
    met = best_r.radius_min >= target
    # the best searched design as a config: the base TOML with its weights and estimator
    x, u = bryson_scales(search.best)
    toml = config_text(cfg.text, x, u, f"weights of the best design of `modelgen study designs` (seed {SEARCH_SEED}): "
                       f"worst-direction radius {search.best_radius:.2f} deg under the paper's conditions")
    pn = ", ".join(f"{v:.6g}" for v in search.best.estimator.process_noise)
    toml += ("\n[estimator]\n# the steady-state Kalman filter (encoders, IMU pitch, gyro rate), as searched\n"
             f'kind = "kalman"\nprocess_noise = [{pn}]   # white accelerations per coordinate\n')
    from modelgen.config import load
    load(model, toml, str(out / "designs_best.toml"))  # the written design must be a valid config
    (out / "designs_best.toml").write_text(toml)
    paper_ok = radii_list[0][1].radius_min < 3.0
    claims = [
        _claim("3.1.3 / 4: under realistic sensing LQR's basin lies below the ~3 deg IMU floor",
               "< 3 deg (their design)", f"default design {radii_list[0][1].radius_min:.1f} deg worst direction",
               "reproduced" if paper_ok else "contradicted", f"same criteria as the sensors study; {cond.text()}"),
        _claim("4: no local LQR-based design holds Minitaur upright with these sensors",
               "LQR abandoned for nonlinear control",
               f"best generated design ({best_label}): {best_r.radius_min:.2f} deg worst direction "
               f"({min(spread):.2f}-{max(spread):.2f} over 5 noise seeds), {best_r.radius_paper_line:.1f} deg on the "
               "paper's line",
               "contradicted" if min(spread) >= 3.0 else "reproduced" if max(spread) < 3.0 else "not testable",
               "judged against the paper's 3 deg floor, worst direction, resolution 0.1 deg, over 5 noise seeds "
               "(contradicted only if every seed reaches 3 deg, reproduced only if none does; straddling it is not "
               "decidable here); an LQR with a Kalman filter and a gyro is still a local linear design")]
    results = {"study": name, "conditions": cond.text(), "recoverable_radius_min_deg": round(limit, 4),
               "recoverable_source": limit_src, "designs": entries,
               "target": {"radius_min_deg": round(target, 4), "rule": "at least half the physical limit, and 9 deg "
                          "(3x the IMU floor) if the limit allows it", "best": best_label,
                          "best_radius_min_deg": round(best_r.radius_min, 3), "met": bool(met),
                          "best_radius_min_deg_over_seeds": [round(v, 3) for v in spread]},
               "search": {"seed": SEARCH_SEED, "candidates": [
                   {"label": lab, "factors": {k: round(v, 6) for k, v in f.items()}, "radius_min_deg": rm,
                    "radius_paper_line_deg": rl, "linearly_stable": st} for lab, f, rm, rl, st in search.rows]},
               "claims": claims, "criteria": _criteria(model, cfg, opts)}
    (out / "results.json").write_text(json.dumps(results, indent=2, default=float) + "\n")
    header = ["design", "estimator", "radius, worst direction (deg)", "radius, paper's line (deg)",
              "worst / physical limit", "what"]
    _write_csv(out / f"{name}.csv", header, rows)
    dirs = radii_list[0][1].directions_deg
    plots.radius(dirs, radii_list[0][1].radius_deg, out / f"{name}.png", xlabel="direction in (gamma0, phi0 - 90) (deg)",
                 extra=[(lab, list(r.radius_deg)) for lab, r, _ in radii_list[1:]], marks=[("paper's line", PAPER_LINE_DEG)],
                 label="default")
    md = [f"# {title}", "", f"Conditions: {cond.text()}. A run counts if it converges or holds (angles within "
          "tol_q of upright over the settle window); radii by bisection along 16 rays (issue 7's criteria).", "",
          _markdown_table(header, rows), "", f"![{name}]({name}.png)", "",
          f"- physical limit (any controller, ideal knowledge of the state; {limit_src}): {limit:.2f} deg worst direction",
          f"- target: {target:.2f} deg (half the limit{'; 9 deg allowed' if limit >= 18 else '; the limit is below 18 deg, so 9 deg is out of reach'}): "
          f"best design {best_label} {best_r.radius_min:.2f} deg ({min(spread):.2f}-{max(spread):.2f} over 5 noise "
          f"seeds): **{'met' if met else 'not met'}**"
          + ("" if met else f" (short by {target - best_r.radius_min:.2f} deg)"),
          "- the paper: under 3 deg (its Fig. 5 and section 3.1.3)",
          "- the best searched design is written as a config: designs_best.toml (its LQR weights and its Kalman filter)",
          "- every design runs as its generated header does: each tick the simulator calls the header's "
          "controller_step (gate, hold, estimator, law, clamp) on raw readings, in the firmware's precision (float)",
          "", *_claims_md(claims)]
    (out / f"{name}.md").write_text("\n".join(md) + "\n")
    return StudyResult(name, title, [f"{name}.md", f"{name}.csv", f"{name}.png", "results.json", "designs_best.toml"])


STUDIES = {
    "table1": study_table1,
    "table2": study_table2,
    "fig2": study_fig2,
    "gains": study_gains,
    "fig7": study_fig7,
    "sensors": study_sensors,
    "legmass": study_legmass,
    "recoverable": study_recoverable,
    "designs": study_designs,
}


NOT_IN_REPRODUCE = ()


def run_study(name, model, cfg, opts: StudyOptions, out: Path, extra_configs=()) -> StudyResult:
    if name not in STUDIES:
        raise InputError(f"unknown study {name!r} (studies: {', '.join(STUDIES)})")
    opts.check()
    # The basin maps are over (gamma0, phi0) with the leg at delta: the paper's stance model.
    if not model.extras.get("leg") or "m" not in cfg.parameters:
        raise InputError(f"study {name!r} needs a model with a 5-bar leg, leg angle and body pitch, like minitaur "
                         f"(model {model.name} has none)")
    _check_study(name, cfg, model)
    out.mkdir(parents=True, exist_ok=True)
    if name == "designs":
        return study_designs(model, cfg, opts, out, tuple(extra_configs))
    return STUDIES[name](model, cfg, opts, out)


def _check_study(name, cfg, model):
    """What a study needs of the config, checked before anything is written."""
    if name == "gains" and cfg.derivative_gain_cap is None:
        raise InputError(f"{cfg.source}: the gains study needs 'lqr.derivative_gain_cap'")
    if name in ("recoverable", "designs") and cfg.motor_torque_limit is None:
        raise InputError(f"{cfg.source}: the {name} study needs 'leg.motor_torque_limit'")
    if name == "designs":
        from modelgen.config import load
        from modelgen.design.search import bryson_scales, config_text
        x, u = bryson_scales(cfg)  # diagonal, positive weights: the search scales them
        # the best design is written by rewriting this config's text: refuse now, not after the search
        load(model, config_text(cfg.text, x, u, "check", cfg.source), cfg.source)
    if name == "legmass" and model.name != "minitaur":
        raise InputError(f"study 'legmass' runs a design for the massless minitaur model on minitaur_legs "
                         f"(model {model.name} is not minitaur)")


def reproduce(model, cfg, opts: StudyOptions, out: Path) -> list[StudyResult]:
    opts.check()
    if not model.extras.get("leg"):
        raise InputError(f"reproduce needs the paper's stance model with a 5-bar leg (model {model.name} has none)")
    # the paper's studies, then beyond it: "recoverable" (minutes of IPOPT)
    names = [n for n in STUDIES if n not in NOT_IN_REPRODUCE and (n != "legmass" or model.name == "minitaur")]
    for name in names:
        _check_study(name, cfg, model)
    out.mkdir(parents=True, exist_ok=True)
    results = [run_study(n, model, cfg, opts, out) for n in names]
    lines = ["# Reproduction of Topping et al., SPIE 2016, section 3", "",
             "Generated by `modelgen reproduce`. Each study: a Markdown page, its table as CSV, its figure.", ""]
    import json
    all_claims = []
    for r in results:
        links = ", ".join(f"[{f}]({f})" for f in r.files)
        lines.append(f"- **{r.title}**: {links}")
        for f in r.files:
            if f.endswith(".json"):
                all_claims += [(r.title, c) for c in json.loads((out / f).read_text())["claims"]]
    lines += ["", "## The paper's claims, judged", "",
              _markdown_table(["study", "claim", "paper", "ours", "verdict", "reason"],
                              [[t, c["claim"], c["paper"], c["ours"], f"**{c['verdict']}**", c["reason"]]
                               for t, c in all_claims])]
    counts = {v: sum(c["verdict"] == v for _, c in all_claims) for v in VERDICTS}
    lines += ["", "Verdicts: " + ", ".join(f"{n} {v}" for v, n in counts.items()) + "."]
    (out / "index.md").write_text("\n".join(lines) + "\n")
    return results
