"""Numbers that do not depend on the host: the design's matrix functions with results that are a
function of their inputs alone, not of the BLAS kernels numpy and scipy pick for the CPU.

LAPACK's answers differ between kernels in the last bits (about 1e-12 relative for the
Minitaur's Riccati solutions: OpenBLAS's Prescott, Sandybridge, Haswell and SkylakeX kernels
give four different K), and a generated file printing 12 digits would follow them. So:

- ``expm``: scaling and squaring of a Taylor series in plain Python floats (IEEE double, one
  fixed order of operations: the same bits on every host), for the ZOH and Van Loan blocks.
- ``refine_care`` / ``refine_dare``: scipy's solution improved by Newton steps whose residual is
  formed in 40-digit arithmetic (mpmath) and whose correction is solved in double; each step
  gains ~12 digits, so after three the 40-digit solution no longer depends on where scipy
  started, and its rounding to double is the same everywhere.
- ``eigvals``: numpy's eigenvalues, each refined the same way (Newton on (M - lambda I) v = 0);
  one that does not converge (a multiple eigenvalue) is returned as numpy gave it, rounded to
  8 significant digits (the accuracy of a double eigenvalue of multiplicity 2).
"""
from __future__ import annotations

import math
import warnings

import mpmath
import numpy as np
import scipy.linalg as la

DPS = 40           # digits of the residuals
STEPS = 6          # Newton steps at most
PRECISE_MAX = 30   # states: larger problems keep scipy's answer (a 40-digit residual costs n^3)


def _mp(M):
    M = np.atleast_2d(np.asarray(M))
    conv = (lambda v: mpmath.mpc(complex(v))) if np.iscomplexobj(M) else (lambda v: mpmath.mpf(float(v)))
    return mpmath.matrix([[conv(v) for v in row] for row in M])


def _float(M, complex_: bool = False) -> np.ndarray:
    conv = (lambda v: complex(v)) if complex_ else (lambda v: float(mpmath.re(v)))
    return np.array([[conv(M[i, j]) for j in range(M.cols)] for i in range(M.rows)],
                    dtype=complex if complex_ else float)


def _clean(X: np.ndarray) -> np.ndarray:
    """Entries below 1e-30 of the largest are exact zeros (structural ones come out of the
    40-digit arithmetic at 1e-48, at a level that depends on the starting point)."""
    X = np.array(X, dtype=float)
    X[np.abs(X) < 1e-30 * (np.abs(X).max() if X.size else 0.0)] = 0.0
    return X


# -- expm in plain Python floats ------------------------------------------------------------------

def _matmul(X, Y):
    cols = list(zip(*Y))
    return [[sum(a * b for a, b in zip(row, col)) for col in cols] for row in X]


def expm(M) -> np.ndarray:
    """exp(M) for a small real matrix, bit-reproducible: M / 2^s with ||M / 2^s||_1 <= 1/2, its
    Taylor series to 1e-20 (order 18), squared s times; in Python floats."""
    M = np.asarray(M, dtype=float)
    n = M.shape[0]
    norm = float(np.max(np.sum(np.abs(M), axis=0))) if n else 0.0
    s = max(0, math.ceil(math.log2(norm / 0.5))) if norm > 0.5 else 0
    X = [[float(v) / 2.0**s for v in row] for row in M.tolist()]
    eye = [[1.0 if i == j else 0.0 for j in range(n)] for i in range(n)]
    E, term = [r[:] for r in eye], [r[:] for r in eye]
    for k in range(1, 19):
        term = [[v / k for v in row] for row in _matmul(term, X)]
        E = [[a + b for a, b in zip(r1, r2)] for r1, r2 in zip(E, term)]
    for _ in range(s):
        E = _matmul(E, E)
    return np.array(E, dtype=float).reshape(n, n)


# -- Riccati equations ----------------------------------------------------------------------------

def _small(S) -> bool:
    return S.shape[0] <= PRECISE_MAX


def refine_care(A, B, Q, R, N, S) -> tuple[np.ndarray, np.ndarray]:
    """(S, K) of the CARE A'S + SA - (SB + N) R^-1 (B'S + N') + Q = 0 from scipy's S (Newton-
    Kleinman: (A - BK)' X + X (A - BK) = -residual)."""
    if not _small(S):
        return S, np.linalg.solve(R, B.T @ S + N.T)
    with mpmath.workdps(DPS):
        a, b, q, r, nn, s = (_mp(M) for M in (A, B, Q, R, N, S))
        r_inv = r ** -1
        for _ in range(STEPS):
            k = r_inv * (b.T * s + nn.T)
            res = a.T * s + s * a - (s * b + nn) * k + q
            acl = _float(a - b * k)
            with warnings.catch_warnings():  # an ill-conditioned correction only converges slower
                warnings.simplefilter("ignore", la.LinAlgWarning)
                x = la.solve_continuous_lyapunov(acl.T, -_float(res))
            x = (x + x.T) / 2
            s = s + _mp(x)
            if np.max(np.abs(x)) <= 1e-34 * max(1.0, float(mpmath.mnorm(s, 1))):
                break
        k = r_inv * (b.T * s + nn.T)
        return _clean(_float((s + s.T) / 2)), _clean(_float(k))


def refine_dare(A, B, Q, R, N, S) -> tuple[np.ndarray, np.ndarray]:
    """(S, K) of the DARE S = A'SA - (A'SB + N)(R + B'SB)^-1 (B'SA + N') + Q from scipy's S
    (Newton-Hewer: X = (A - BK)' X (A - BK) + residual)."""
    if not _small(S):
        return S, np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A + N.T)
    with mpmath.workdps(DPS):
        a, b, q, r, nn, s = (_mp(M) for M in (A, B, Q, R, N, S))
        for _ in range(STEPS):
            k = (r + b.T * s * b) ** -1 * (b.T * s * a + nn.T)
            res = a.T * s * a - (a.T * s * b + nn) * k + q - s
            acl = _float(a - b * k)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", la.LinAlgWarning)
                x = la.solve_discrete_lyapunov(acl.T, _float(res))
            x = (x + x.T) / 2
            s = s + _mp(x)
            if np.max(np.abs(x)) <= 1e-34 * max(1.0, float(mpmath.mnorm(s, 1))):
                break
        k = (r + b.T * s * b) ** -1 * (b.T * s * a + nn.T)
        return _clean(_float((s + s.T) / 2)), _clean(_float(k))


def product(*Ms) -> np.ndarray:
    """M1 M2 ... in 40 digits, rounded once: the same bits on every host."""
    with mpmath.workdps(DPS):
        out = _mp(Ms[0])
        for M in Ms[1:]:
            out = out * _mp(M)
        return _float(out)


def filter_gain(P, C, V) -> tuple[np.ndarray, np.ndarray]:
    """The corrector's L = P C' (C P C' + V)^-1 and the posterior (I - L C) P, in 40 digits."""
    with mpmath.workdps(DPS):
        p, c, v = _mp(P), _mp(C), _mp(V)
        L = p * c.T * (c * p * c.T + v) ** -1
        post = p - L * c * p
        return _clean(_float(L)), _clean(_float((post + post.T) / 2))


def spectral_radius(M) -> float:
    """max |eigenvalue|, the largest ones refined (eigvals); host-independent."""
    M = np.asarray(M, dtype=float)
    if not M.size:
        return 0.0
    w_all, V = np.linalg.eig(M)
    top = np.max(np.abs(w_all))
    if not _small(M):
        return float(top)
    with mpmath.workdps(DPS):
        m = _mp(M)
    best = 0.0
    for i, lam in enumerate(w_all):
        if abs(lam) < top * (1 - 1e-6) or lam.imag < 0:
            continue
        got = _refine_eig(m, M, complex(lam), V[:, i])
        best = max(best, abs(got) if got is not None else float(f"{abs(lam):.7e}"))
    return float(best)


# -- eigenvalues ----------------------------------------------------------------------------------

def _refine_eig(m, M: np.ndarray, lam: complex, v: np.ndarray) -> complex | None:
    """Newton on [(M - lam I) v; c v - 1] = 0 (c = v^H / |v|^2 fixed), residual in 40 digits,
    correction in double; None if it does not converge."""
    n = M.shape[0]
    real = lam.imag == 0
    dtype = float if real else complex
    v = (v.real if real else v).astype(dtype)
    c = v.conj() / np.vdot(v, v).real
    J = np.zeros((n + 1, n + 1), dtype=dtype)
    J[n, :n] = c
    with mpmath.workdps(DPS):
        lm = mpmath.mpf(lam.real) if real else mpmath.mpc(lam.real, lam.imag)
        vm = _mp(v.reshape(-1, 1))
        cm = _mp(c.reshape(1, -1))
        for _ in range(STEPS):
            r = np.r_[_float(m * vm - lm * vm, not real).ravel(), complex((cm * vm)[0, 0] - 1)]
            J[:n, :n] = M - (lam if not real else lam.real) * np.eye(n)
            J[:n, n] = -_float(vm, not real).ravel()
            d = np.linalg.solve(J, -(r.real if real else r))
            vm = vm + _mp(d[:n].reshape(-1, 1))
            lm = lm + (mpmath.mpf(float(d[n].real)) if real else mpmath.mpc(d[n].real, d[n].imag))
            lam = complex(lm)
            if abs(d[n]) <= 1e-30 * max(1.0, abs(lam)):
                return lam
    return None


def eigvals(M) -> np.ndarray:
    """Eigenvalues of a real matrix, host-independent (module docstring); conjugate pairs exact."""
    M = np.asarray(M, dtype=float)
    w, V = np.linalg.eig(M)
    if not _small(M):
        return w
    out = np.array(w, dtype=complex)  # an unmatched one keeps numpy's value
    with mpmath.workdps(DPS):
        m = _mp(M)
    done = set()
    for i, lam in enumerate(w):
        if i in done:
            continue
        if lam.imag < 0:  # its partner (imag > 0) gives it
            continue
        got = _refine_eig(m, M, complex(lam), V[:, i])
        if got is None:
            got = complex(float(f"{lam.real:.7e}"), float(f"{lam.imag:.7e}"))
        out[i] = got
        done.add(i)
        if lam.imag > 0:
            j = min((k for k in range(len(w)) if k not in done and w[k].imag < 0),
                    key=lambda k: abs(w[k] - np.conj(lam)))
            out[j] = np.conj(got)
            done.add(j)
    return out
