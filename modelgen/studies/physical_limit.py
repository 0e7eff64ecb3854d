"""The recoverable study: the physical limit of recovery under the motor-torque limit and the
ground (design.recovery, studies.limit), for two admissible sets, beside the LQR's basin.
"""
from __future__ import annotations

import json
import pickle
from dataclasses import replace

import numpy as np

from modelgen.about import EXAMPLES
from modelgen.config import builtin, load, read_text
from modelgen.errors import InputError
from modelgen.files import write_whole
from modelgen.sim import SimSettings, program, simulate
from modelgen.studies import plots
from modelgen.studies.basin import N_DIRECTIONS, PAPER_LINE_DEG, RESOLUTION_DEG, radii
from modelgen.studies.limit import HALVINGS, converged_limit, problem_for
from modelgen.design.mirror import problem_mirror
from modelgen.studies.pages import StudyResult, claim, claims_md, criteria_text, json_text, markdown_table, write_csv
from modelgen.design.farthest import FARTHEST_REGULARISER
from modelgen.design.recovery import ADMISSIBLE_SETS, IPOPT_EFFORT, REPEATED, SOLVED_BEFORE, Method, Recovery
from modelgen.design.replay import TOLERANCES, worst_pitch_deg
from modelgen.symbolic.model import model_hash

BASE = Method(horizon=1.0, control_interval=0.02, step=0.005)   # the first stage; then 1.5 T, 2 T, ...


def settings(opts) -> dict:
    """What the study's numbers depend on besides the config (designs reuses a result only if equal)."""
    quick = opts.grid < 11  # tests and --grid < 11: 4 directions, 4 deg, one horizon, no halving
    return {"resolution_deg": 4.0 if quick else 0.25, "r_start_deg": 4.0 if quick else 2.0,
            "horizon_factors": [1.0] if quick else [1.0, 1.5, 2.0, 3.0, 4.0], "refine": not quick,
            "halvings": HALVINGS, "search": f"farthest start (the error maximised), regulariser {FARTHEST_REGULARISER:g} "
            "(checked halved); warm starts from a recovery in the set over the horizon; the horizon checked longer, the "
            "control interval and the step halved, the setting a check confirms kept", "mu": opts.settings.mu, "quick": quick,
            "mirror_symmetry": True, "replay_tolerances": dict(TOLERANCES), "ipopt_effort": dict(IPOPT_EFFORT),
            "sets": limit_sets(opts)}


def limit_sets(opts) -> list:
    """The admissible sets to run, conservative first (its recoveries start the permissive search)."""
    return [s for s in ("conservative", "permissive") if s in opts.limit_sets]


LIMIT_SET = "conservative"   # designs are measured against it (a library's plans keep it unless plan_max_pitch widens)


def shipped_limit_path(model):
    """The shipped result of this study for ``model``'s built-in config (examples/): both sets'
    16-direction stages, about half an hour on 2 cores, which the tests and designs read."""
    return EXAMPLES / f"{model.name}.recoverable.json"


def limit_record(model, cfg, opts, out) -> dict:
    """The physical limit the designs are measured against: the LIMIT_SET's worst direction, its
    convergence table, admissible set, worst margins and starts, from the first of: recoverable.json
    in ``out``, the shipped result (shipped_limit_path), each only if written for this config,
    this model and these settings with that set run; else this study run here for that set."""
    found = _written_for(model, cfg, opts, [(out / "recoverable.json", "recoverable.json"),
                                            (shipped_limit_path(model), f"the shipped {shipped_limit_path(model).name}")])
    if found is not None:
        return found
    study_recoverable(model, cfg, replace(opts, limit_sets=(LIMIT_SET,)), out)
    return _record(json.loads((out / "recoverable.json").read_text()), "recoverable.json (computed here)")


def paper_plant_path(model):
    """The shipped config of the paper's true plant (the built-in's, mass off as Conditions says)."""
    return EXAMPLES / f"{model.name}_paper_plant.toml"


def paper_plant_limit(model, cfg, plant: dict, opts) -> dict | None:
    """The LIMIT_SET's limit of the true plant (``cfg``'s parameters with ``plant``'s): no
    controller holds more there, whatever it knows of the state. The shipped result of
    paper_plant_path's config if that is ``cfg`` (the built-in) with ``plant`` and the result is
    for it and these settings; else None (`modelgen study recoverable` on it: not run here)."""
    path = paper_plant_path(model)
    if not path.is_file() or cfg.digest != builtin(model.name).digest:
        return None
    true = load(model, read_text(path), str(path))
    if true.parameters != {**cfg.parameters, **plant}:
        return None
    result = path.with_suffix(".recoverable.json")
    return _written_for(model, true, opts, [(result, f"the shipped {result.name}")])


def _written_for(model, cfg, opts, candidates) -> dict | None:
    """_record of the first of ``candidates`` [(file, source)] written for this config, model and
    settings with LIMIT_SET run (None if none is); a damaged one refused in one line."""
    want = {k: v for k, v in json.loads(json.dumps(settings(opts))).items() if k != "sets"}
    for f, src in candidates:
        if not f.is_file():
            continue
        try:
            data = json.loads(f.read_text())
            if (data.get("config_sha256"), data.get("model_sha256")) == (cfg.digest, model_hash(model)) and \
                    {k: v for k, v in data.get("settings", {}).items() if k != "sets"} == want and \
                    LIMIT_SET in data.get("sets", {}):
                return _record(data, src)
        except (ValueError, AttributeError, KeyError, TypeError, StopIteration) as exc:
            raise InputError(f"{f}: not a result of the recoverable study ({type(exc).__name__}: {exc}); "
                             "remove it or run `modelgen study recoverable` again") from None
    return None


def _record(data, source) -> dict:
    st = data["sets"][LIMIT_SET]
    worst = next(c for c in st["cases"] if c["direction_deg"] == st["worst_direction_deg"])
    return {"set": LIMIT_SET, "source": source, "radius_min_deg": st["radius_min_deg"],
            "worst_direction_deg": st["worst_direction_deg"], "converged": st["converged"],
            "resolution_deg": data["settings"]["resolution_deg"],
            "admissible_set": st["admissible_set"], "method": st["method"], "convergence": st["convergence"],
            "worst_margins": worst["worst_margins"],
            "ipopt_starts": sum(t["ipopt_starts"] for t in st["convergence"]),
            "other_sets": {k: v["radius_min_deg"] for k, v in data["sets"].items() if k != LIMIT_SET}}


def regulariser_bias_bound(lim) -> float:
    """How far the farthest start's regulariser c can lower a radius: the unregularised farthest point is a
    candidate of the regularised problem, so r(0) - r(c) <= c E(0), and the effort E (design.recovery: the
    squared torques' integral in units of the limit) is at most 2 x the horizon (both motors at the limit)."""
    return float(lim.regulariser * 2.0 * lim.method.horizon)


def convergence_md(table, resolution) -> list:
    """The convergence table as Markdown lines."""
    return [markdown_table(["knob", "role", "horizon (s)", "control interval (ms)", "RK4 step (ms)", "regulariser",
                            "IPOPT iterations (restoration)", "worst-direction radius (deg)",
                            "largest change of a direction (deg)", "IPOPT starts", "wall time (min)"],
                           [[t["knob"], t["role"], f"{t['horizon_s']:g}", f"{1000 * t['control_interval_s']:g}",
                             f"{1000 * t['step_s']:g}", f"{t['regulariser']:g}", f"{t['ipopt_effort']['max_iter']} "
                             f"({t['ipopt_effort']['max_resto_iter']})", f"{t['radius_min_deg']:.2f}",
                             "-" if t["max_change_deg"] is None else f"{t['max_change_deg']:.2f}",
                             t["ipopt_starts"], "-" if t.get("elapsed_s") is None else f"{t['elapsed_s'] / 60:.1f}"]
                            for t in table]),
            f"(a knob passes if no direction moves by more than the resolution, {resolution:g} deg; a check "
            "continues each ray's recovery, a search solves every start)"]


def recovery_record(problem, ray) -> dict | None:
    """The ray's recovery to replay without the solver (the limit's evidence): its torques and its
    state at the start of every control interval (the nodes between follow by the problem's RK4;
    an open-loop replay of the whole horizon would diverge, the model being unstable)."""
    rec = ray.recovery
    if rec is None:
        return None
    s = problem.substeps
    return {"direction_deg": ray.direction_deg, "radius_deg": ray.radius_deg, "method": problem.method.text(),
            "x0": [float(v) for v in rec.x0],
            "interval_states": [[float(v) for v in x] for x in rec.x[::s]],
            "tau1": [float(v) for v in rec.torques[:, 0]], "tau2": [float(v) for v in rec.torques[:, 1]]}


def recovery_from_record(problem, record: dict) -> Recovery:
    """The Recovery a recovery_record holds, on ``problem`` (the record's method): every node
    between two interval starts by the problem's RK4 from the first, as the optimiser had it;
    to be judged by design.replay (feasible here means only: as recorded)."""
    s = problem.substeps
    starts = np.asarray(record["interval_states"], float)
    tq = np.c_[record["tau1"], record["tau2"]]
    if starts.shape != (problem.intervals + 1, len(problem.model.states)) or tq.shape != (problem.intervals, 2):
        raise InputError(f"a recovery record of {starts.shape[0] - 1} intervals is not one of {problem.method.text()}")
    x = np.empty((problem.intervals * s + 1, starts.shape[1]))
    for k in range(problem.intervals):
        x[k * s] = starts[k]
        for j in range(1, s):
            x[k * s + j] = np.array(problem.rk4(x[k * s + j - 1], tq[k])).ravel()
    x[-1] = starts[-1]
    return Recovery(np.asarray(record["x0"], float), True, "recorded", 0, problem.t.copy(), x, tq, problem.V(x[-1]))


def stage_starts(stage) -> int:
    """IPOPT starts a stage solved (searched rays; a repeated start is recorded, not solved)."""
    return sum(a[1] not in (REPEATED, SOLVED_BEFORE) for r in stage.rays if r.mirror_of is None for sv in r.solves
               for a in sv["attempts"])


STAGES_DIR = "recoverable.stages"   # in the report directory: each finished stage, to go on from


class StageStore:
    """The study's finished stages in ``out``/recoverable.stages/ (a pickle per stage and set, and
    a manifest of what they were computed for): a study cut off, or stopped, goes on from them
    when run again with the same config, model, directions and settings; for anything else the
    old stages are removed first. A set's stages are kept under the sets run up to it (the
    permissive set's depend on whether the conservative set's recoveries started it), so running
    one set does not discard another's. The pickles are the study's own output: load only your own."""

    def __init__(self, out, key: dict):
        self.dir, self.key = out / STAGES_DIR, json.loads(json.dumps(key))
        manifest = self.dir / "manifest.json"
        self.matches = manifest.is_file() and self._read(manifest, lambda b: json.loads(b.decode())) == self.key
        self.saved: dict = {}

    def _read(self, path, parse):
        """A saved file, parsed; a damaged one is refused in one line, left as it is."""
        try:
            return parse(path.read_bytes())
        except (OSError, ValueError, EOFError, pickle.UnpicklingError, AttributeError, ImportError, IndexError,
                KeyError, TypeError) as exc:   # what a damaged or truncated pickle or JSON file raises
            raise InputError(f"{path}: a damaged saved stage of the recoverable study ({type(exc).__name__}); "
                             f"remove {self.dir} to start again") from None

    def _path(self, chain, n):
        return self.dir / f"{'+'.join(chain)}-{n}.pkl"

    def load(self, chain) -> list:
        """The saved stages of the last set of ``chain`` (the sets run, in order, up to it)."""
        out = []
        while self.matches and self._path(chain, len(out) + 1).is_file():
            out.append(self._read(self._path(chain, len(out) + 1), pickle.loads))
        return out

    def save(self, chain, stage) -> None:
        """The next stage of the last set of ``chain`` (called in order, resumed ones too), written
        whole (a temporary file renamed); one already saved is kept."""
        if not self.matches:
            if self.dir.is_dir():
                for f in self.dir.glob("*.pkl"):
                    f.unlink()
            self.dir.mkdir(parents=True, exist_ok=True)
            write_whole(self.dir / "manifest.json", json.dumps(self.key, indent=2).encode())
            self.matches = True
        n = self.saved[chain] = self.saved.get(chain, 0) + 1
        if not self._path(chain, n).is_file():
            write_whole(self._path(chain, n), pickle.dumps(stage))


def _set(name, mu):
    return replace(ADMISSIBLE_SETS[name], mu=mu)


def study_recoverable(model, cfg, opts, out, resume=None):
    """The physical limit (issues 12 and 23): per direction and admissible set, the largest
    initial error from which some admissible motor-torque history returns the model to the LQR's
    certified neighbourhood, converged in the method's knobs, beside the default design's basin.
    ``resume``: {set name: the Stages of a run cut off} (studies.limit.converged_limit)."""
    name, title = "recoverable", "The physical limit: the largest recoverable error, any controller"
    st = settings(opts)
    res = st["resolution_deg"]
    all_angles = [float(a) for a in np.arange(N_DIRECTIONS) * 360.0 / N_DIRECTIONS]
    angles = [0.0, 90.0, 180.0, PAPER_LINE_DEG] if st["quick"] else all_angles
    lqr = radii(model, cfg, opts)
    lqr_at = dict(zip(all_angles, lqr.radius_deg))
    lqr_min = min(lqr_at[a] for a in angles)
    results = {"study": name, "config_sha256": cfg.digest, "model_sha256": model_hash(model), "settings": st,
               "directions_deg": angles,
               "solver": f"CasADi Opti + IPOPT (local, exact Hessians, compiled), at most {IPOPT_EFFORT['max_iter']} "
               f"iterations per start, {IPOPT_EFFORT['max_resto_iter']} successive in its restoration phase (doubled in "
               "the last stage)", "replay_tolerances": TOLERANCES, "terminal_set": None, "default_lqr": lqr.as_dict(),
               "sets": {}, "criteria": criteria_text(model, cfg, opts)}
    md_sets, rows, per_set, seeds = [], [], {}, None
    # the conservative set first: its recoveries are permissive too, and start the permissive
    # search (from the straight line and the LQR alone IPOPT found none at 4 deg along 0 and 180
    # deg, where conservative recoveries from 8 deg exist)
    store = StageStore(out, {"config_sha256": cfg.digest, "model_sha256": model_hash(model),
                             "settings": {k: v for k, v in st.items() if k != "sets"}, "directions_deg": angles})
    for set_name in st["sets"]:
        ad = _set(set_name, st["mu"])
        kw = {"admissible": ad, "ipopt": dict(IPOPT_EFFORT)}
        chain = tuple(st["sets"][:st["sets"].index(set_name) + 1])
        done = list((resume or {}).get(set_name, ())) or store.load(chain)
        try:
            lim = converged_limit(model, cfg, angles, BASE, opts.executor, kw, opts.progress, resolution=res,
                                  horizon_factors=tuple(st["horizon_factors"]), refine=st["refine"], seeds=seeds,
                                  halvings=st["halvings"], resume=done, symmetric=True, r_start=st["r_start_deg"],
                                  r_max=45.0, on_stage=lambda stage, chain=chain: store.save(chain, stage))
        except InputError as exc:
            if not done:
                raise
            raise InputError(f"{exc} (the {set_name} set's stages saved in {store.dir}: remove them to start "
                             "again)") from None
        seeds = lim.rays
        problem = problem_for(model, cfg, {**kw, "method": lim.method})
        results["terminal_set"] = (f"V(x) <= level of the simulator's convergence certificate "
                                   f"(level {problem.certificate.level:.6g})")
        per_set[set_name] = (ad, lim, problem)
        mirrored = {r.direction_deg: r.mirror_of for r in lim.rays if r.mirror_of is not None}
        pm, why_not = problem_mirror(problem)
        results["symmetry"] = {"proven": pm.model.statement if pm else None, "not_used_because": why_not,
                               "mirrored_directions_deg": mirrored}
        worst = min(lim.rays, key=lambda r: r.radius_deg)
        table = [{"knob": s.knob, "role": "check" if s.check else "search", "horizon_s": s.method.horizon,
                  "control_interval_s": s.method.control_interval, "step_s": s.method.step,
                  "regulariser": s.regulariser, "ipopt_effort": s.effort,
                  # radii to 1e-4 deg (IPOPT's maxima carry more digits than they mean)
                  "radius_min_deg": round(min(r.radius_deg for r in s.rays), 4),
                  "radius_deg": [round(r.radius_deg, 4) for r in s.rays], "ipopt_starts": stage_starts(s),
                  "max_change_deg": None if np.isnan(s.change_deg) else round(s.change_deg, 4),
                  "elapsed_s": None if np.isnan(s.elapsed_s) else round(s.elapsed_s, 1)} for s in lim.stages]
        cases = []
        for ray in lim.rays:
            rec = ray.recovery
            cases.append({"direction_deg": ray.direction_deg, "mirror_of_deg": ray.mirror_of,
                          "radius_deg": round(ray.radius_deg, 4),
                          "first_failure_deg": ray.first_failure_deg if np.isfinite(ray.first_failure_deg) else None,
                          "lqr_radius_deg": lqr_at[ray.direction_deg],
                          "worst_margins": rec.margins if rec is not None else None,
                          "pitch_swing_deg": worst_pitch_deg(problem, rec) if rec is not None else None,
                          "solves": ray.solves})
        r_min = worst.radius_deg
        results["sets"][set_name] = {
            "admissible_set": ad.text(cfg), "method": lim.method.text(), "regulariser": lim.regulariser,
            "regulariser_bias_bound_deg": regulariser_bias_bound(lim), "converged": lim.converged,
            "horizon_converged": lim.horizon_converged, "resumed_stages": len(done), "radius_min_deg": round(r_min, 4),
            "worst_direction_deg": worst.direction_deg,
            "radius_paper_line_deg": round(lim.rays[angles.index(PAPER_LINE_DEG)].radius_deg, 4),
            "convergence": table, "cases": cases}
        label = "the limit" if lim.converged else "NOT CONVERGED (not the limit)"
        md_sets += [f"## {set_name} set: {r_min:.2f} deg in the worst direction ({worst.direction_deg:g} deg), {label}",
                    "", f"- admissible: {ad.text(cfg)}",
                    f"- reported at: {lim.method.text()}, farthest-start regulariser {lim.regulariser:g} (it lowers "
                    f"no radius by more than {regulariser_bias_bound(lim):.2g} deg)",
                    *([f"- {len(done)} of its {len(lim.stages)} stages resumed from an earlier run (not solved again)"]
                      if done else []), "",
                    "Convergence (each stage seeded by the one before):", "",
                    *convergence_md(table, res), ""]
        handover = None
        if worst.recovery is not None:  # the generated C controller takes over where the recovery ends
            prog = program(model, cfg, settings=SimSettings(t_final=3.0))
            handover = simulate(prog, worst.recovery.x[-1], 0).outcome
        results["sets"][set_name]["worst_direction_handover"] = handover
        results["sets"][set_name]["worst_recovery"] = recovery_record(problem, worst)
        if worst.recovery is not None:
            m = worst.recovery.margins
            md_sets += ["Worst margins of the worst direction's recovery on its adaptive replay (negative: violated; "
                        "tolerances in recoverable.json): " + ", ".join(f"{k} {v:.3g}" for k, v in m.items())
                        + f"; the body swings {worst_pitch_deg(problem, worst.recovery):.0f} deg from upright; the closed-loop "
                        f"simulator (the generated C controller) started where it ends: **{handover}**.", ""]
        for ray in lim.rays:
            fail = "r_max (45) reached" if not np.isfinite(ray.first_failure_deg) else "local maximum"
            # starts IPOPT ran (a repeat of a failed one is kept in the record, not solved again)
            starts = sum(a[1] not in (REPEATED, SOLVED_BEFORE) for s in ray.solves for a in s["attempts"])
            where = f"{ray.direction_deg:g}" + (f" (mirror of {ray.mirror_of:g})" if ray.mirror_of is not None else "")
            rows.append([set_name, where, f"{ray.radius_deg:.2f}", fail,
                         f"{lqr_at[ray.direction_deg]:.1f}", len(ray.solves), starts])
    sets = results["sets"]
    for k in ("permissive", "conservative"):
        results[f"recoverable_radius_min{'' if k == 'permissive' else '_' + k}_deg"] = \
            sets[k]["radius_min_deg"] if k in sets else None
    results["recoverable_radius_paper_line_deg"] = sets["permissive"]["radius_paper_line_deg"] if "permissive" in sets \
        else None
    # the claim on the widest set run (a conservative recovery is a permissive one too)
    top = "permissive" if "permissive" in sets else "conservative"
    r_min = sets[top]["radius_min_deg"]
    ratio = r_min / lqr_min if lqr_min > 0 else float("inf")
    gap = (r_min - res) / (lqr_min + RESOLUTION_DEG) if lqr_min + RESOLUTION_DEG > 0 else 0
    others = "; ".join(f"{sets[k]['radius_min_deg']:.2f} deg {k}" for k in sets if k != top)
    claims = [claim("Sec. 4: local LQR designs are too fragile for Minitaur's stance; the limit is the design, "
                     "not the actuators", "LQR fails; nonlinear control pursued",
                     f"with these motors recoveries exist from {r_min:.2f} deg in the worst direction ({top} set"
                     f"{'; ' + others if others else ''}); the default LQR's basin there is {lqr_min:.1f} deg "
                     f"({ratio:.1f}x less)", "reproduced" if gap >= 1.5 and sets[top]["converged"] else
                     "not testable" if not sets[top]["converged"] else "contradicted",
                     f"criterion: the converged limit at least 1.5x the LQR radius after taking the brackets against "
                     f"the claim ((limit - {res:g}) / (LQR + {RESOLUTION_DEG:g}) = {gap:.2f}); IPOPT is local, so the "
                     "limit is a verified recovery found, not a bound proven")]
    results["claims"] = claims
    (out / f"{name}.json").write_text(json_text(results))
    header = ["admissible set", "direction (deg)", "recoverable radius (deg)",
              "a local maximum (or r_max reached)", f"default LQR radius (deg, +-{RESOLUTION_DEG:g})",
              "starts recorded", "IPOPT starts"]
    write_csv(out / f"{name}.csv", header, rows)
    plots.radius(angles, [c["radius_deg"] for c in sets[top]["cases"]], out / f"{name}.png",
                 xlabel="direction in (gamma0, phi0 - 90) (deg)",
                 extra=[(f"{k} set", [c["radius_deg"] for c in sets[k]["cases"]]) for k in sets if k != top]
                 + [("default LQR basin radius", [lqr_at[a] for a in angles])],
                 marks=[("paper's line", PAPER_LINE_DEG)], label=f"{top} set (any controller)")
    swing = max((c["pitch_swing_deg"] or 0.0) for c in sets[top]["cases"])
    md = [f"# {title}", "",
          "Per direction in (gamma0, phi0 - 90), the largest initial error (zero initial velocities, leg at delta) "
          "from which *some* admissible motor-torque history brings the stance model into the set where the "
          "simulator calls a run converged, from which the LQR holds it. Direct multiple shooting in CasADi with a "
          "state node at every RK4 step and every constraint at both ends of every step, IPOPT; per direction the "
          "error itself is a decision and maximised (the farthest start along the ray: a converged solve is a "
          "local maximum, so no error a little farther has a recovery near it); every solve replayed by adaptive "
          "RK45 and rejected if the replay misses a node or violates a constraint between the nodes beyond its "
          "tolerance; per direction and searched stage at least three starts (the previous stage's recovery "
          "continued and the neighbouring directions'; at the first stage the straight line, the clamped LQR's "
          "rollout and the neighbours'), the radius the farthest verified one; a knob's check continues each "
          "direction's recovery to the knob's next setting (the other starts only if it falls short).", "",
          f"- terminal set: {results['terminal_set']}",
          "- symmetry: " + (f"{results['symmetry']['proven']}; so the recovery problem is mirror-symmetric (every "
                            "constraint, the start and the LQR's certified set invariant, the motor torques mapped "
                            "accordingly): a direction whose mirror image is searched is not searched, its recovery is "
                            "the mirrored one, verified on its own adaptive replay (rows marked 'mirror of')"
                            if results["symmetry"]["proven"] else f"not used ({results['symmetry']['not_used_because']})"),
          "- what the radius means: a verified recovery was found from there; IPOPT is local, so it is a lower "
          "bound of this model's limit (an upper bound for controllers only where the failures are real)",
          f"- the permissive set allows the body to swing any distance from upright and to touch the ground with its "
          "front (clearance >= 0); the conservative set does not (pitch within 45 deg, 5 cm clearance, 5 N of toe "
          f"load); the {top} set's recoveries here swing the body up to {swing:.0f} deg from upright",
          "- sets run: " + ", ".join(sets) + ("" if len(sets) == 2 else
                                              f" (not run: {', '.join(k for k in ADMISSIBLE_SETS if k not in sets)})"),
          "",
          *md_sets, markdown_table(header, rows), "", f"![{name}]({name}.png)", "", *claims_md(claims)]
    (out / f"{name}.md").write_text("\n".join(md) + "\n")
    return StudyResult(name, title, [f"{name}.md", f"{name}.csv", f"{name}.png", f"{name}.json"])
