"""The design search (issue 12): candidates reproducible from a seed, designs as configs."""
import numpy as np
import pytest

from modelgen.config import builtin, load
from modelgen.errors import InputError
from modelgen.studies.search import GROUPS, bryson_scales, candidates, config_text, design_from
from modelgen.symbolic import models


@pytest.fixture(scope="module")
def minitaur():
    return models.get("minitaur"), builtin("minitaur")


def test_candidates_reproducible_from_the_seed_and_start_at_the_default(minitaur):
    _, cfg = minitaur
    a, b, c = candidates(cfg, 9, 3, kalman=True), candidates(cfg, 9, 3, kalman=True), candidates(cfg, 9, 4, kalman=True)
    assert a == b and a != c
    assert a[0] == {**{g: 1.0 for g in GROUPS}, "process_noise": 1.0}
    assert len(a) == 9 and len({tuple(sorted(f.items())) for f in a}) == 9
    for f in a:  # inside the stated ranges
        assert all(10 ** -1.5 <= f[g] <= 10 ** 1.5 for g in GROUPS) and 0.1 <= f["process_noise"] <= 10 ** 1.5


def test_unit_factors_reproduce_the_base_weights_and_factors_scale_bryson(minitaur):
    _, cfg = minitaur
    same = design_from(cfg, {g: 1.0 for g in GROUPS}, "differences", "same")
    assert np.allclose(same.Q, cfg.Q, rtol=1e-12) and np.allclose(same.R, cfg.R, rtol=1e-12)
    x0, u0 = bryson_scales(cfg)
    d = design_from(cfg, {**{g: 1.0 for g in GROUPS}, "angles": 2.0, "hip_torque": 0.5, "process_noise": 3.0},
                    "kalman", "scaled")
    x, u = bryson_scales(d)
    assert np.allclose(x / x0, [1, 2, 2, 1, 1, 1]) and np.allclose(u / u0, [1, 0.5])
    assert d.estimator.kind == "kalman" and d.estimator.process_noise == (3.0, 3.0, 3.0)


def test_config_text_round_trips_the_weights(minitaur):
    model, cfg = minitaur
    x, u = np.array([0.02, 0.3, 0.1, 1.0, 3.0, 0.7]), np.array([20.0, 4.0])
    text = config_text(cfg.text, x, u, "a searched design") + '\n[estimator]\nkind = "kalman"\nprocess_noise = [1, 2, 3]\n'
    c = load(model, text, "round trip")
    xr, ur = bryson_scales(c)
    assert np.allclose(xr, x, rtol=1e-5) and np.allclose(ur, u, rtol=1e-5)
    assert c.estimator.process_noise == (1.0, 2.0, 3.0)
    # an [estimator] already in the base is replaced, not duplicated
    again = config_text(text, x, u, "again") + '\n[estimator]\nkind = "gyro"\n'
    assert load(model, again, "again").estimator.kind == "gyro"


def test_search_refuses_non_diagonal_weights(minitaur):
    import dataclasses
    _, cfg = minitaur
    Q = cfg.Q.copy()
    Q[0, 1] = Q[1, 0] = 1e-3
    with pytest.raises(InputError, match="diagonal Q and R"):
        candidates(dataclasses.replace(cfg, Q=Q), 4, 0)


def test_robust_example_builds_with_its_estimator_reported(minitaur, tmp_path):
    """examples/minitaur_robust.toml (the designs study's best, checked in): loads, builds, its
    Kalman filter designed into the report (stable separation eigenvalues) and into the header's
    controller step, which reads the gyro."""
    from modelgen import ROOT
    from modelgen.build import build_outputs
    model, _ = minitaur
    c = load(model, (ROOT / "examples" / "minitaur_robust.toml").read_text(), "examples/minitaur_robust.toml")
    assert c.estimator.kind == "kalman"
    files, report = build_outputs(model, c)
    est = report["estimator"]
    assert est["in_header"] is True and est["separation_spectral_radius"] < 1
    header = files["minitaur.h"]
    assert "#define MINITAUR_HAS_GYRO 1" in header and "minitaur_kalman_correct(est->xhat, y, minitaur_kf_L);" in header
    assert "minitaur_kalman_transient_gain(est->kf_ticks, Lk);" in header   # the transient after a seed


def test_estimator_refused_for_a_model_without_the_stance_sensors():
    from modelgen import ROOT
    model = models.get("acrobot")
    text = (ROOT / "examples" / "acrobot.toml").read_text() + '\n[estimator]\nkind = "gyro"\n'
    with pytest.raises(InputError, match="needs the stance model's IMU and gyro"):
        load(model, text, "acrobot.toml")


def test_config_text_replaces_weights_written_over_several_lines(minitaur):
    model, cfg = minitaur
    base = cfg.text.replace("x_max = [0.01, 0.2, 0.2, 0.5, 2.0, 2.0]", "x_max = [0.01, 0.2, 0.2,  # angles\n    0.5, 2.0,\n    2.0]")
    assert base != cfg.text
    x, u = np.array([0.02, 0.3, 0.1, 1.0, 3.0, 0.7]), np.array([20.0, 4.0])
    c = load(model, config_text(base, x, u, "multi-line"), "multi-line")
    assert np.allclose(bryson_scales(c)[0], x, rtol=1e-5)


def test_a_candidate_whose_header_loop_is_unstable_scores_no_basin(minitaur):
    """The search builds each candidate's header; a loop the build refuses (here every candidate
    with the paper's capped derivative gains) is a row with no basin, not a crash; when no
    candidate is left the search says so in one line."""
    import dataclasses

    from modelgen.errors import UnstableLoopError
    from modelgen.sim import program
    from modelgen.studies.basin import StudyOptions
    from modelgen.studies.search import weight_search
    model, cfg = minitaur
    capped = dataclasses.replace(cfg, apply_cap=True)
    with pytest.raises(UnstableLoopError):
        program(model, capped)
    with pytest.raises(InputError, match="no candidate of the design search"):
        weight_search(model, capped, StudyOptions(), n=2, seed=0, estimator="differences", refine=0)


def test_outcome_counts_tell_falls_from_standing_runs(minitaur):
    """The spread of a radius's one-run verdict: every run counted once under its outcome; from
    upright the searched LQG under the paper's conditions stands in nearly every run (measured:
    0-1 falls of 256 over four seed sets), from 15 deg (five times its worst radius) it falls
    except near the paper's line, whose directions hold beyond 40 deg (measured: 27 of 32 fall,
    5 converge)."""
    from modelgen import ROOT
    from modelgen.config import read_text
    from modelgen.sim import OUTCOMES
    from modelgen.studies.basin import StudyOptions
    from modelgen.studies.search import outcome_counts

    model = minitaur[0]
    path = ROOT / "examples" / "minitaur_robust.toml"
    cfg = load(model, read_text(path), str(path))
    opts = StudyOptions()
    up = outcome_counts(model, cfg, opts, 0.0, runs=32)
    assert list(up) == list(OUTCOMES) and sum(up.values()) == 32
    assert up["fell"] <= 1 and up["converged"] + up["holds"] >= 24
    far = outcome_counts(model, cfg, opts, 15.0, runs=32)
    assert sum(far.values()) == 32 and far["fell"] >= 22 and 1 <= far["converged"] <= 10


def test_the_designs_table_runs_as_long_as_its_longest_design_asks(minitaur):
    """studies.designs.table_horizon: one run length for every design of the table, none cut
    short: the longest of the study's and of the designs' own [simulation] t_final (the library
    example's 3 s, where the built-in's is unset and the study's 2 s); the study's own when
    --t-final asked for it (the CLI's flag sets t_final_given)."""
    from modelgen import ROOT
    from modelgen.config import read_text
    from modelgen.sim import SimSettings
    from modelgen.studies.basin import StudyOptions
    from modelgen.studies.designs import table_horizon

    model, base = minitaur
    library = load(model, read_text(ROOT / "examples" / "minitaur_recovery.toml"), "minitaur_recovery.toml")
    assert library.simulation.t_final == 3.0
    opts = StudyOptions(settings=SimSettings(t_final=2.0))
    assert table_horizon(opts, [base, library]) == 3.0
    assert table_horizon(opts, [base]) == 2.0
    assert table_horizon(StudyOptions(settings=SimSettings(t_final=4.0)), [base, library]) == 4.0
    assert table_horizon(StudyOptions(settings=SimSettings(t_final=1.0), t_final_given=True), [base, library]) == 1.0
