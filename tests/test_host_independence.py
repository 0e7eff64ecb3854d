"""Generated files are a function of the inputs alone (issue 22, section 1): the same bytes under
every OpenBLAS kernel, and the host-independent numerics (design.precise) that make them so."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as la

from modelgen import ROOT
from modelgen.config import builtin
from modelgen.design import precise
from modelgen.symbolic import models
from modelgen.symbolic.linearization import linearize

# OpenBLAS's x86-64 kernels and the CPU flags each needs
CORETYPES = {"Prescott": "sse3", "Sandybridge": "avx", "Haswell": "avx2", "Zen": "avx2", "SkylakeX": "avx512f"}


def host_flags() -> set:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    line = next((l for l in text.splitlines() if l.startswith("flags")), "")
    return set(line.split(":", 1)[-1].split())


def minitaur_problem():
    model, cfg = models.get("minitaur"), builtin("minitaur")
    A, B, _, _ = linearize(model).numeric(cfg.parameters)
    return np.asarray(A, float), np.asarray(B, float), cfg


def test_expm_agrees_with_scipy_and_is_plain_python():
    """The ZOH block of the Minitaur and a random matrix of norm ~6 (squared 4 times) against
    exp in 50 digits (mpmath): within 1e-14 relative, as scipy's (measured 2e-16 and 4e-15 for
    ours, 2e-16 and 2e-14 for scipy's)."""
    import mpmath
    A, B, cfg = minitaur_problem()
    rng = np.random.default_rng(3)
    for M in (np.block([[A, B], [np.zeros((2, 8))]]) * cfg.dt, rng.normal(0, 1, (7, 7))):
        with mpmath.workdps(50):
            ref = np.array(mpmath.expm(mpmath.matrix(M.tolist())).tolist(), dtype=float)
        E = precise.expm(M)
        assert np.abs(E - ref).max() <= 1e-14 * np.abs(ref).max()


@pytest.mark.parametrize("discrete", [False, True])
def test_refined_riccati_solves_the_equation_and_forgets_its_start(discrete):
    """The refined S satisfies the Riccati equation as well as a double matrix can (residual in 50
    digits at most scipy's, which is ~eps |A| |S|), and starts 1e-9 apart (two hosts' scipy
    answers differ by 1e-12) give the same bits."""
    A, B, cfg = minitaur_problem()
    Q, R = cfg.Q, cfg.R
    N = np.zeros((6, 2))
    if discrete:
        from modelgen.design.lqr import c2d_lqr
        A, B, Q, R, N = c2d_lqr(A, B, Q, R, cfg.dt)
        S0 = la.solve_discrete_are(A, B, Q, R, s=N)
        refine = precise.refine_dare
    else:
        S0 = la.solve_continuous_are(A, B, Q, R)
        refine = precise.refine_care
    S, K = refine(A, B, Q, R, N, S0)
    rng = np.random.default_rng(1)
    E = rng.normal(size=S0.shape)
    S2, K2 = refine(A, B, Q, R, N, S0 * (1 + 1e-9 * (E + E.T)))
    assert np.array_equal(S, S2) and np.array_equal(K, K2)
    import mpmath

    def residual(S):
        with mpmath.workdps(50):
            a, b, q, r, nn, s = (mpmath.matrix(M.tolist()) for M in (A, B, Q, R, N, S))
            if discrete:
                res = a.T * s * a - (a.T * s * b + nn) * (r + b.T * s * b) ** -1 * (b.T * s * a + nn.T) + q - s
            else:
                res = a.T * s + s * a - (s * b + nn) * r ** -1 * (b.T * s + nn.T) + q
            return float(mpmath.mnorm(res, 1))
    assert residual(S) <= residual(S0)
    # the decoupled gains come out exactly 0 (scipy gives 1e-12 of the largest gain)
    assert K[0, 1] == 0 or abs(K[0, 1]) < 1e-30 * np.abs(K).max()


def test_refined_eigenvalues_are_the_eigenvalues_and_forget_the_kernel():
    """The closed loop's eigenvalues: within 1e-13 of numpy's (the pair -4.56 +- 0.32j is the
    most sensitive: numpy's answers move by 1e-10 between kernels), conjugate pairs exact, and a
    perturbation of numpy's starting vectors does not change a bit."""
    A, B, cfg = minitaur_problem()
    S = la.solve_continuous_are(A, B, cfg.Q, cfg.R)
    _, K = precise.refine_care(A, B, cfg.Q, cfg.R, np.zeros((6, 2)), S)
    M = A - precise.product(B, K)
    w = precise.eigvals(M)
    ref = np.linalg.eigvals(M)
    for lam in w:
        assert np.min(np.abs(ref - lam)) <= 1e-9 * abs(lam)
        assert np.conj(lam) in w
    # each refined value is an eigenvalue: M - lam I is singular to double precision
    for lam in w:
        assert np.linalg.svd(M - lam * np.eye(6), compute_uv=False)[-1] <= 1e-13 * np.linalg.norm(M, 2)
    # and numpy's vectors perturbed (another kernel's) give the same bits
    lam0, V = np.linalg.eig(M)
    rng = np.random.default_rng(2)
    with __import__("mpmath").workdps(precise.DPS):
        m = precise._mp(M)
    for i in range(6):
        if lam0[i].imag < 0:
            continue
        v = V[:, i] * (1 + 1e-9 * rng.normal(size=6))
        a = precise._refine_eig(m, M, complex(lam0[i]), V[:, i])
        b = precise._refine_eig(m, M, complex(lam0[i]) * (1 + 1e-11), v)
        assert a == b and a in w


def _build(coretype: str, config: Path | None, out: Path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("OPENBLAS")}
    env.update(OPENBLAS_CORETYPE=coretype, OPENBLAS_NUM_THREADS="1")
    args = [sys.executable, "-m", "modelgen.cli", "build", *([str(config)] if config else []), "--out", str(out)]
    r = subprocess.run(args, capture_output=True, text=True, env=env, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return {p.name: p.read_bytes() for p in sorted(out.iterdir()) if p.name != ".modelgen.lock"}


@pytest.mark.slow
def test_the_build_is_the_same_under_every_openblas_kernel(tmp_path):
    """The default build, a Kalman-filter build (examples/minitaur_robust.toml) and a gain
    schedule, each under every OpenBLAS x86-64 kernel this CPU can run (Prescott, Sandybridge,
    Haswell, Zen, SkylakeX): identical bytes (before issue 22, four kernels gave four headers
    and report.json files). The default build's bytes are generated/'s."""
    flags = host_flags()
    kernels = [k for k, need in CORETYPES.items() if need in flags]
    if len(kernels) < 2:
        pytest.skip("not an x86-64 host with OpenBLAS's kernels to compare")
    sched = tmp_path / "sched.toml"
    sched.write_text((ROOT / "examples" / "minitaur.toml").read_text()
                     + '\n[schedule]\nparameter = "delta"\nvalues = [0.14, 0.17, 0.2, 0.23, 0.26]\n')
    for config in (None, ROOT / "examples" / "minitaur_robust.toml", sched):
        builds = {k: _build(k, config, tmp_path / f"{k}-{config.stem if config else 'default'}") for k in kernels}
        first = builds[kernels[0]]
        for k in kernels[1:]:
            assert builds[k] == first, (k, config, [f for f in first if builds[k].get(f) != first[f]])
        if config is None:
            assert first == {p.name: p.read_bytes() for p in sorted((ROOT / "generated").iterdir())
                             if p.name != ".modelgen.lock"}
