"""Studies and their CLI: outputs written, paper numbers beside ours, bad parameters refused."""
import csv

import numpy as np
import pytest
from cli_runner import run_cli

from modelgen import ROOT
from modelgen.config import builtin
from modelgen.studies import run_study
from modelgen.studies.basin import Basin, StudyOptions
from modelgen.symbolic import models


def run(*args):
    return run_cli(*args)


def test_basin_radius_and_fraction():
    axis = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    G, P = np.meshgrid(axis, axis)
    outcome = np.where(np.hypot(G, P) <= 1.5, 0, 1)
    b = Basin(axis, axis, outcome, None)
    assert b.radius() == pytest.approx(np.hypot(2, 0))  # nearest failing cell
    assert b.fraction() == pytest.approx(9 / 25)


@pytest.mark.slow
def test_table1_study_outputs(tmp_path):
    model, cfg = models.get("minitaur"), builtin("minitaur")
    res = run_study("table1", model, cfg, StudyOptions(grid=5, diagonal_max=12), tmp_path)
    for f in res.files:
        assert (tmp_path / f).stat().st_size > 0
    rows = list(csv.reader((tmp_path / "table1_mass_error.csv").open()))
    assert rows[0][0] == "mass error (%)" and [r[0] for r in rows[1:]] == ["0", "1", "2", "5"]
    assert [r[2] for r in rows[1:]] == ["(15, 75)", "(15, 75)", "(10, 80)", "none"]  # the paper's column
    md = (tmp_path / "table1_mass_error.md").read_text()
    assert "Q = diag(" in md and "seed 2016" in md and "converged =" in md


@pytest.mark.slow
def test_cli_study_and_reproduce(tmp_path):
    r = run("study", "fig7", "--grid", "3", "--out", str(tmp_path / "s"), "--workers", "2")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "s" / "fig7_ground_reaction.png").is_file()
    r = run("reproduce", "--grid", "3", "--out", str(tmp_path / "r"), "--workers", "2", "--t-final", "1.0")
    assert r.returncode == 0, r.stderr
    index = (tmp_path / "r" / "index.md").read_text()
    assert "## The paper's claims, judged" in index and "Verdicts:" in index
    for name in ("table1_mass_error", "table2_leg_error", "fig2_leg_length_error", "fig5_6_reduced_gains",
                 "fig7_ground_reaction", "sensors", "legmass", "recoverable", "designs"):
        assert f"({name}.md)" in index and (tmp_path / "r" / f"{name}.png").is_file()
    # beyond the paper: the physical limit and the designs, with what issue 12 asks results.json to hold
    import json

    from modelgen.config import load
    res = json.loads((tmp_path / "r" / "results.json").read_text())
    rec = json.loads((tmp_path / "r" / "recoverable.json").read_text())
    # the designs are measured against the conservative set's limit of the recoverable study run before
    lim = res["physical_limit"]
    assert lim["source"] == "recoverable.json" and lim["set"] == "conservative"
    assert lim["radius_min_deg"] == rec["recoverable_radius_min_conservative_deg"] >= 0
    assert lim["convergence"] == rec["sets"]["conservative"]["convergence"]
    assert round(rec["sets"]["conservative"]["worst_recovery"]["radius_deg"], 4) == lim["radius_min_deg"]
    assert res["physical_limit_true_plant"] is None   # shipped for the full settings only, not computed there
    assert "the true plant's physical limit (the conditions' mass" in (tmp_path / "r" / "designs.md").read_text()
    # the quick study's 180 deg is the mirror of its 0 deg (proven, not searched), its table has each stage's effort
    assert rec["symmetry"]["proven"].startswith("mirror gamma -> -gamma, phi -> pi - phi, tau -> -tau")
    assert rec["symmetry"]["mirrored_directions_deg"] == {"180.0": 0.0}
    for st in rec["sets"].values():
        assert [c["mirror_of_deg"] for c in st["cases"]] == [None, None, 0.0, None]
        assert st["convergence"][0]["ipopt_effort"] == {"max_iter": 300, "max_resto_iter": 30}
    names = [d["name"] for d in res["designs"]]
    assert names[:7] == ["default", "gyro", "lqg", "search", "contact", "library", "robust"]
    # the shipped library's plans leave the conservative set (plan_max_pitch): its row says so
    lib = res["designs"][names.index("library")]["description"]
    assert "its plans keep the body within 60 deg of upright, outside the conservative set" in lib, lib
    for d in res["designs"]:
        assert d["radius_min_deg"] == d["radii"]["radius_min_deg"] >= 0 and d["config"]
        assert d["cases"]["paper_pinned"]["radii"] == d["radii"]
        ends = d["paper_pinned_outcomes"]
        assert list(ends["by_error_deg"]) == ["0", "1", "2", "3"]
        assert all(sum(n.values()) == ends["runs"] == 16 for n in ends["by_error_deg"].values())
        # strict contact only adds ways to fail (a run that never slips or lifts off is the pinned
        # run, same noise): direction by direction it is at most the pinned radius
        for sensors in ("ideal", "paper"):
            strict, pinned = (d["cases"][f"{sensors}_{c}"]["radii"]["radius_by_direction_deg"] for c in ("strict", "pinned"))
            assert strict.keys() == pinned.keys() and all(strict[a] <= pinned[a] for a in strict), (d["name"], sensors)
    # the default slips where [contact] holds (measured at this quick setting: 0.4 against 0.9 deg)
    by = {d["name"]: d["cases"] for d in res["designs"]}
    assert by["default"]["ideal_strict"]["radius_min_deg"] < by["contact"]["ideal_strict"]["radius_min_deg"]
    for k, t in res["targets_issue24"].items():
        best = max(c[k]["radius_min_deg"] for c in by.values())
        assert t["best_deg"] == best and t["met"] == (best >= t["target_deg"])
    assert res["target"]["met"] == (res["target"]["best_radius_min_deg"] >= res["target"]["radius_min_deg"])
    # the paper's claim 4 (LQR-based designs) is judged on the best design without a library
    ours = next(c for c in res["claims"] if c["claim"].startswith("4: no local LQR-based design"))["ours"]
    lin = max((d for d in res["designs"] if d["name"] != "library"), key=lambda d: d["radius_min_deg"])
    assert ours.startswith(f"best LQR-based design ({lin['name']};") and "radius_min_deg_other_seeds" in lin, ours
    best = load(models.get("minitaur"), (tmp_path / "r" / "designs_best.toml").read_text(), "designs_best.toml")
    assert best.estimator.kind == "kalman" and len(best.estimator.process_noise) == 3
    assert "Sec. 4: local LQR designs are too fragile" in index and "no local LQR-based design holds" in index


@pytest.mark.slow
def test_the_recoverable_study_runs_the_sets_asked_for(tmp_path):
    """--sets conservative: that set alone, the page says which was not run, the claim is judged
    on it, and the result has what the designs read (its worst recovery at the reported radius)."""
    import json

    r = run("study", "recoverable", "--grid", "3", "--sets", "conservative", "--out", str(tmp_path), "--workers", "2")
    assert r.returncode == 0, r.stderr
    rec = json.loads((tmp_path / "recoverable.json").read_text())
    assert list(rec["sets"]) == ["conservative"] == rec["settings"]["sets"]
    assert rec["recoverable_radius_min_deg"] is None and rec["recoverable_radius_min_conservative_deg"] >= 0
    cons = rec["sets"]["conservative"]
    assert round(cons["worst_recovery"]["radius_deg"], 4) == cons["radius_min_deg"]
    assert all(t["ipopt_starts"] > 0 and t["elapsed_s"] > 0 for t in cons["convergence"])
    md = (tmp_path / "recoverable.md").read_text()
    assert "sets run: conservative (not run: permissive)" in md and "(conservative set" in md
    # run again, it goes on from the saved stages: no ray is searched, the same result
    from modelgen.studies import limit, physical_limit

    def searched(*a, **k):
        raise AssertionError("a stage was solved again")
    saved = sorted(p.name for p in (tmp_path / "recoverable.stages").iterdir())
    assert saved == ["conservative-1.pkl", "manifest.json"]
    model, cfg = models.get("minitaur"), builtin("minitaur")
    opts = StudyOptions(grid=3, limit_sets=("conservative",))
    real = limit.ray_limits
    limit.ray_limits = searched
    try:
        physical_limit.study_recoverable(model, cfg, opts, tmp_path)
        again = json.loads((tmp_path / "recoverable.json").read_text())
        assert again["sets"]["conservative"].pop("resumed_stages") == 1 and cons.pop("resumed_stages") == 0
        assert again == rec
        # other settings: the saved stages are not theirs, so the study would solve
        with pytest.raises(AssertionError, match="solved again"):
            physical_limit.study_recoverable(model, cfg, StudyOptions(grid=3, limit_sets=("permissive",)), tmp_path)
    finally:
        limit.ray_limits = real


def test_cli_simulate(tmp_path):
    r = run("simulate", "--gamma0", "3", "--phi0", "-3", "--plant", "I_b=0.156", "--out", str(tmp_path / "traj"))
    assert r.returncode == 0 and "converged" in r.stdout, r.stderr
    lines = (tmp_path / "traj.csv").read_text().splitlines()
    assert lines[0].startswith("t,l,gamma,phi") and len(lines) == 2001


@pytest.mark.parametrize("args,fragment", [
    (["study", "table9"], "unknown study 'table9'"),
    (["study", "table1", "--grid", "-4"], "grid size must be an integer >= 2"),
    (["study", "table1", "--grid", "0"], "grid size"),
    (["study", "table1", "--span", "120"], "span must be in (0, 90)"),
    (["study", "table1", "--workers", "0"], "--workers must be at least 1"),
    (["study", "table1", "--t-final", "0.1"], "--t-final must exceed"),
    (["study", "table1", "--grid", "abc"], "invalid int value"),
    (["study", "recoverable", "--sets", "lenient"], "--sets must name each of permissive, conservative at most once"),
    (["study", "recoverable", "--sets", "conservative,conservative"], "at most once"),
    (["study", "table2", "examples/acrobot.toml"], "needs a model with a 5-bar leg"),
    (["study", "table1", "examples/minitaur.toml", "examples/minitaur.toml"], "only the designs study compares"),
    (["study", "designs", "examples/minitaur.toml", "examples/acrobot.toml"], "differs from the base config's minitaur"),
    (["simulate", "--t-final", "-1"], "--t-final must exceed"),
    (["simulate", "--plant", "mass=3"], "expected NAME=VALUE"),
    (["simulate", "--plant", "I_b=heavy"], "is not a number"),
    (["simulate", "--plant", "I_b=-1"], "I_b must be positive"),
])
def test_bad_study_parameters(args, fragment):
    r = run(*args)
    assert r.returncode == 2, r.stdout + r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and fragment in lines[0] and "Traceback" not in r.stderr


def test_reproduce_refuses_before_writing(tmp_path):
    text = (ROOT / "examples" / "minitaur.toml").read_text()
    cfg = tmp_path / "nocap.toml"
    cfg.write_text("\n".join(l for l in text.splitlines() if not l.startswith(("derivative_gain_cap", "apply_cap"))))
    r = run("reproduce", str(cfg), "--grid", "3", "--out", str(tmp_path / "r"))
    assert r.returncode == 2 and "derivative_gain_cap" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "r").exists()


def test_impossible_tolerances_refused():
    from modelgen.errors import InputError
    from modelgen.sim import SimSettings
    model = models.get("minitaur")
    with pytest.raises(InputError, match="impossible tolerances"):
        SimSettings(tol_q=(0.5, 2.0, 2.0)).criteria(model, builtin("minitaur"))
    with pytest.raises(InputError, match="positive"):
        SimSettings(fall_q=(0.1, -1, 0.1)).criteria(model, builtin("minitaur"))


def test_linearly_unstable_loop_has_radius_zero():
    """The capped ("reduced") gains destabilise the default design (report.json: eigenvalues
    outside the unit circle); a 2 s simulation from 1 deg still looks converged, the radius
    must not: it is 0."""
    from modelgen.studies.basin import closed_loop_spectral_radius, radii
    model, cfg = models.get("minitaur"), builtin("minitaur")
    rho = closed_loop_spectral_radius(model, cfg, gains="reduced")
    import json
    report = json.loads((ROOT / "generated" / "report.json").read_text())
    assert (rho >= 1) == (not report["reduced_gains"]["stable_discrete"])
    r = radii(model, cfg, StudyOptions(), gains="reduced")
    assert not r.linearly_stable and r.radius_min == 0 and max(r.radius_deg) == 0
    assert radii(model, cfg, StudyOptions()).linearly_stable


def test_bisection_radius_agrees_with_a_fine_scan():
    """Along the worst ray the bisection radius is within its resolution below the first
    failure of a 0.02 deg scan."""
    from modelgen.sim import run_many
    from modelgen.studies.basin import RESOLUTION_DEG, radii, seeds_for, x0_grid
    model, cfg = models.get("minitaur"), builtin("minitaur")
    opts = StudyOptions()
    r = radii(model, cfg, opts)
    j = int(np.argmin(r.radius_deg))
    a = np.radians(r.directions_deg[j])
    scan = np.arange(0.02, r.radius_deg[j] + 1.0, 0.02)
    out, _ = run_many(opts.program(model, cfg), x0_grid(model, cfg, scan * np.cos(a), scan * np.sin(a)),
                      seeds_for(0, len(scan)))
    first_fail = scan[np.argmax(out != 0)]
    assert np.any(out != 0)
    assert r.radius_deg[j] < first_fail <= r.radius_deg[j] + RESOLUTION_DEG + 0.02


@pytest.mark.slow
def test_table1_results_respond_to_the_mass_error(tmp_path):
    """results.json per case: a study that ignored its parameter would give equal radii."""
    import json
    model, cfg = models.get("minitaur"), builtin("minitaur")
    run_study("table1", model, cfg, StudyOptions(grid=3, diagonal_max=3), tmp_path)
    res = json.loads((tmp_path / "table1_mass_error.json").read_text())
    cases = {c["case"]: c for c in res["cases"]}
    assert set(res["criteria"]) >= {"converged", "radius", "linearly_stable"}
    zero, five = cases["mass error 0 %"], cases["mass error 5 %"]
    assert five["plant"] == {"m": 5.25} and zero["plant"] == {"m": 5.0}
    assert five["radius_paper_line_deg"] < zero["radius_paper_line_deg"] - 0.5
    for c in res["cases"]:
        assert len(c["radius_by_direction_deg"]) >= 16 and c["resolution_deg"] <= 0.1
        assert c["radius_min_deg"] == min(c["radius_by_direction_deg"].values())


@pytest.mark.slow
def test_every_study_judges_its_claims(tmp_path):
    """Each study's results.json lists claims with a verdict and a reason; Table 1's 5 % claim
    ("nothing converges") is judged from our radius, not copied."""
    import json

    from modelgen.studies.pages import VERDICTS
    model, cfg = models.get("minitaur"), builtin("minitaur")
    opts = StudyOptions(grid=3, diagonal_max=3)
    for name in ("table1", "gains", "fig7"):
        res = run_study(name, model, cfg, opts, tmp_path)
        data = json.loads((tmp_path / next(f for f in res.files if f.endswith(".json"))).read_text())
        assert data["claims"] and all(c["verdict"] in VERDICTS and c["reason"] for c in data["claims"])
        md = (tmp_path / res.files[0]).read_text()
        assert "## The paper's claims, judged" in md
    t1 = json.loads((tmp_path / "table1_mass_error.json").read_text())
    five = next(c for c in t1["claims"] if c["claim"].startswith("mass error 5 %"))
    case = next(c for c in t1["cases"] if c["case"] == "mass error 5 %")
    assert five["verdict"] == ("contradicted" if case["radius_paper_line_deg"] > 0 else "reproduced")
    gains = json.loads((tmp_path / "fig5_6_reduced_gains.json").read_text())
    assert gains["claims"][0]["verdict"] == "contradicted"  # the capped loop is linearly unstable


def test_weights_cannot_reach_the_cap_by_scaling_R():
    """As R grows the LQR gains tend to the minimum-energy stabilizer: for the Minitaur its
    gamma', phi' gains stay above 10, each design stays stable, and the gains decrease."""
    from modelgen.studies.paper import weights_for_the_cap
    model, cfg = models.get("minitaur"), builtin("minitaur")
    rows = weights_for_the_cap(model, cfg, scales=(1.0, 1e3, 1e6, 1e8))
    gains = [g for _, g, _ in rows]
    assert all(a > b for a, b in zip(gains, gains[1:])) and gains[-1] > 10.0
    assert abs(gains[-1] - gains[-2]) < 0.01 * gains[-1]  # converged: the limit, not a slow descent
    assert all(rho < 1 for *_, rho in rows)


def test_wilson_interval_matches_scipy():
    from scipy.stats import binomtest

    from modelgen.studies.sensors import wilson
    for k, n in ((0, 40), (3, 40), (20, 40), (40, 40), (7, 13)):
        ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        assert wilson(k, n) == pytest.approx((ci.low, ci.high), abs=2e-4)


def test_noisy_ensemble_reports_probabilities():
    """Quantized encoders (9 useful bits), the paper's idealised loop (true rates): the robot
    holds from small errors for every seed and falls from large ones; the probabilities come
    from 40 seeds per initial error."""
    import dataclasses

    from modelgen.sim import SimSettings, paper_sensors
    from modelgen.studies.sensors import ensemble
    model, cfg = models.get("minitaur"), builtin("minitaur")
    st = SimSettings(sensors=dataclasses.replace(paper_sensors(9), imu_noise_rms=0.0, idealised=True,
                                                     velocity_filter_tau=-1.0))  # true rates
    rows = ensemble(model, cfg, StudyOptions(), st, 45.0, errors_deg=(0.5, 10.0))
    (e0, k0, n0, p0, lo0, hi0), (e1, k1, n1, p1, lo1, hi1) = rows
    assert n0 == n1 == 40 and p0 == 1.0 and p1 == 0.0 and lo0 > 0.9 and hi1 < 0.1


def _linear_stance(u_lim):
    """A linear plant with the stance model's coordinate names: unit masses, l on a spring
    about delta, gamma and phi - 90 deg each an unstable mode (rate sqrt(a)), each coordinate
    with its own input. No 5-bar, no ground contact."""
    import sympy as sp

    from modelgen import config
    from modelgen.symbolic.model import Model, Parameter, dot
    l, gamma, phi = sp.symbols("l gamma phi", real=True)
    a, k, delta = sp.symbols("a k delta", positive=True)
    F, tau, w = sp.symbols("F tau w", real=True)
    model = Model(name="linear_stance", coordinates=(l, gamma, phi), coordinate_units=("m", "rad", "rad"),
                  parameters=(Parameter(a, "1/s^2", "instability"), Parameter(k, "1/s^2", "spring"),
                              Parameter(delta, "m", "rest length")),
                  inputs=(F, tau, w), input_units=("N", "N m", "N m"),
                  kinetic=(dot(l) ** 2 + dot(gamma) ** 2 + dot(phi) ** 2) / 2,
                  potential=k * (l - delta) ** 2 / 2 - a * gamma**2 / 2 - a * (phi - sp.pi / 2) ** 2 / 2,
                  power=F * dot(l) + tau * dot(gamma) + w * dot(phi),
                  equilibrium=((l, delta), (gamma, 0), (phi, sp.pi / 2), (F, 0), (tau, 0), (w, 0)),
                  extras={"leg_length": "l", "leg_angle": "gamma", "pitch": "phi"})
    text = f"""model = "linear_stance"
[parameters]
a = 4.0
k = 1.0
delta = 0.2
[lqr]
Q_diag = [1.0, 1.0, 1.0, 0.1, 0.1, 0.1]
R_diag = [0.1, 0.1, 0.1]
gains = "discrete"
[firmware]
rate_hz = 1000.0
scalar = "double"
prefix = "linear_stance"
u_min = [-{u_lim}, -{u_lim}, -{u_lim}]
u_max = [{u_lim}, {u_lim}, {u_lim}]
"""
    return model, config.load(model, text, "linear_stance.toml")


def test_unsaturated_linear_plant_has_a_global_basin():
    """Linear plant, inputs never saturating: the basin is the whole space, so every ray's
    radius is the search limit (45 deg) exactly."""
    from modelgen.studies.basin import radii
    model, cfg = _linear_stance(1e6)
    r = radii(model, cfg, StudyOptions())
    assert r.linearly_stable and r.radius_deg == [r.r_max_deg] * 16


def test_saturated_linear_plant_respects_the_static_limit():
    """With |tau| <= 0.5 and gamma'' = a gamma + tau (a = 4), no input can stop gamma from
    rest beyond 0.5 / a rad = 7.16 deg: the radius along the gamma axis (ray 0 deg) is below
    that physical bound (to the resolution) and well above zero."""
    from modelgen.studies.basin import RESOLUTION_DEG, radii
    model, cfg = _linear_stance(0.5)
    r = radii(model, cfg, StudyOptions())
    bound = np.degrees(0.5 / 4.0)
    assert 0.5 * bound < r.radius_deg[0] <= bound + RESOLUTION_DEG
    assert r.radius_deg[2] <= np.sqrt(2) * bound + RESOLUTION_DEG  # 45 deg: each coordinate at r / sqrt(2)
    assert r.radius_min < r.r_max_deg
