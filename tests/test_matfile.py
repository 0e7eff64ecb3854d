"""`modelgen build --mat` (issue 22, section 4): the design for MATLAB users, read back by scipy."""
import numpy as np
import scipy.io
import scipy.linalg as la

from cli_runner import run_cli
from modelgen import ROOT
from modelgen.config import builtin, load
from modelgen.design.controller import design_controller
from modelgen.symbolic import models


def test_the_mat_file_holds_the_design(tmp_path):
    """Every matrix read back as the build's design made it (doubles: exact); the discrete
    closed loop from its Ad, Bd, K_discrete is stable and its eigenvalues are the file's; two
    builds give the same bytes (the MAT header's date replaced by what wrote it)."""
    for out in ("a", "b"):
        r = run_cli("build", "--mat", "--out", str(tmp_path / out))
        assert r.returncode == 0, r.stderr
    a, b = (tmp_path / d / "minitaur.mat" for d in ("a", "b"))
    assert a.read_bytes() == b.read_bytes() and a.read_bytes()[:19] == b"MATLAB 5.0 MAT-file"
    m = scipy.io.loadmat(a)
    model, cfg = models.get("minitaur"), builtin("minitaur")
    d = design_controller(model, cfg)
    for name, want in (("A", d.lqr.A), ("B", d.lqr.B), ("Q", cfg.Q), ("R", cfg.R), ("K", d.lqr.K),
                       ("K_discrete", d.lqr.K_discrete), ("Ad", d.lqr.Ad), ("Bd", d.lqr.Bd), ("K_header", d.gains),
                       ("S", d.lqr.P), ("S_discrete", d.lqr.P_discrete)):
        assert np.array_equal(m[name], np.asarray(want, float)), name
    assert np.array_equal(m["x_eq"].ravel(), d.x_eq) and m["dt"][0, 0] == cfg.dt
    eig = np.linalg.eigvals(m["Ad"] - m["Bd"] @ m["K_discrete"])
    assert np.max(np.abs(eig)) < 1
    assert np.allclose(np.sort_complex(eig), np.sort_complex(m["eig_closed_loop_discrete"].ravel()), rtol=1e-12)
    # the continuous S solves the CARE with the file's own matrices
    S = la.solve_continuous_are(m["A"], m["B"], m["Q"], m["R"])
    assert np.abs(S - m["S"]).max() <= 1e-9 * np.abs(S).max()


def test_a_kalman_build_writes_the_filter(tmp_path):
    cfg = ROOT / "examples" / "minitaur_robust.toml"
    r = run_cli("build", str(cfg), "--mat", "--out", str(tmp_path / "k"))
    assert r.returncode == 0, r.stderr
    model = models.get("minitaur")
    c = load(model, cfg.read_text(), str(cfg))
    kf = design_controller(model, c).kalman
    m = scipy.io.loadmat(next((tmp_path / "k").glob("*.mat")))
    for name in ("Ad", "C", "L", "W", "V", "P_prior", "P_post"):
        assert np.array_equal(m[f"kf_{name}"], getattr(kf, name)), name
    # the corrector's gain from the file's own covariance: L = P C' (C P C' + V)^-1
    L = m["kf_P_prior"] @ m["kf_C"].T @ np.linalg.inv(m["kf_C"] @ m["kf_P_prior"] @ m["kf_C"].T + m["kf_V"])
    assert np.abs(L - m["kf_L"]).max() <= 1e-9 * np.abs(L).max()
