"""LQR design with the conventions of MATLAB's and python-control's `lqr`: u = -K x.

    K, S, E = lqr(A, B, Q, R)           continuous: CARE (paper eq. 31-34)
    K, S, E = dlqr(Ad, Bd, Qd, Rd, N)   discrete: DARE
    Ad, Bd, Qd, Rd, N = c2d_lqr(A, B, Q, R, dt)   exact ZOH discretization of plant and cost (as lqrd)
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as la

from modelgen.design import precise


class DesignError(ValueError):
    """An LQR problem that has no stabilizing solution (reported, never patched)."""


def _tol(M: np.ndarray) -> float:
    return max(M.shape) * np.finfo(float).eps * max(1.0, np.linalg.norm(M, 2))


def controllability_matrix(A, B) -> np.ndarray:
    n = A.shape[0]
    blocks, AkB = [], B
    for _ in range(n):
        blocks.append(AkB)
        AkB = A @ AkB
    return np.hstack(blocks)


def kalman_rank(A, B, rtol: float = 1e-9) -> int:
    """Rank of [B, AB, ..., A^(n-1) B] with singular values relative to the largest.
    Columns are scaled first so that units (N vs N m) do not decide the rank."""
    C = controllability_matrix(A, B)
    norms = np.linalg.norm(C, axis=0)
    C = C[:, norms > 0] / norms[norms > 0]
    if C.size == 0:
        return 0
    s = np.linalg.svd(C, compute_uv=False)
    return int(np.sum(s > rtol * s[0]))


def pbh_uncontrollable_modes(A, B, rtol: float = 1e-9) -> list[complex]:
    """Eigenvalues lambda of A with rank [A - lambda I, B] < n (Popov-Belevitch-Hautus)."""
    n = A.shape[0]
    scale = max(1.0, np.linalg.norm(np.hstack([A, B]), 2))
    bad = []
    for lam in np.linalg.eigvals(A):
        s = np.linalg.svd(np.hstack([A - lam * np.eye(n), B]), compute_uv=False)
        if s[-1] <= rtol * scale:
            bad.append(complex(lam))
    return bad


def is_controllable(A, B) -> bool:
    """By the PBH test. The Kalman matrix's numerical rank is not a reliable verdict beyond a
    dozen states (its columns A^k B grow apart by many orders of magnitude: for the 12-link
    cart pendulum, 26 states, its rank reads 17 while no mode is uncontrollable)."""
    return not pbh_uncontrollable_modes(A, B)


def is_stabilizable(A, B, discrete: bool = False) -> bool:
    unstable = (lambda l: abs(l) >= 1 - 1e-12) if discrete else (lambda l: l.real >= -1e-12)
    return not any(unstable(l) for l in pbh_uncontrollable_modes(A, B))


def is_detectable(A, Q, discrete: bool = False) -> bool:
    """(Q^(1/2), A) detectable: the dual of stabilizability."""
    w, V = np.linalg.eigh((Q + Q.T) / 2)
    C = (V * np.sqrt(np.clip(w, 0, None))).T
    return is_stabilizable(A.T, C.T, discrete)


def check_problem(A, B, Q, R, discrete: bool = False) -> None:
    if not is_stabilizable(A, B, discrete):
        modes = ", ".join(f"{l:.4g}" for l in pbh_uncontrollable_modes(A, B))
        raise DesignError(f"(A, B) is not stabilizable: uncontrollable modes {modes}")
    if not is_detectable(A, Q, discrete):
        raise DesignError("(Q^(1/2), A) is not detectable: Q does not see an unstable mode, "
                          "so LQR has no stabilizing solution")


def lqr(A, B, Q, R, N=None):
    """Continuous LQR: K = R^-1 (B' S + N'), S from the CARE, E = eig(A - B K)."""
    A, B, Q, R = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, Q, R))
    check_problem(A, B, Q, R)
    N = np.zeros((A.shape[0], B.shape[1])) if N is None else np.asarray(N, float)
    S = _care(A, B, Q, R, N)
    S, K = precise.refine_care(A, B, Q, R, N, S)  # the same bits on every host (design.precise)
    return K, S, precise.eigvals(A - precise.product(B, K))


def _care(A, B, Q, R, N):
    """The CARE's stabilizing solution: scipy's Schur method, balanced and then not, on the
    problem and then on it rescaled (states by sqrt(Q_ii), inputs by sqrt(R_ii): a diagonal
    similarity that evens out the Hamiltonian's scales), each answer accepted only if its closed
    loop is stable; design.precise then polishes it by Newton steps. scipy fails on some solvable
    problems (the 12-link cart pendulum with Q x 1e4: "Failed to find a finite solution"; the
    rescaled problem solves). One that fails every way is refused in one line, with what to
    change, never an internal error."""
    q, r = np.diag(Q).copy(), np.diag(R).copy()
    scalings = [(np.ones(len(q)), np.ones(len(r)))]
    if np.all(q > 0) and np.all(r > 0):
        scalings.append((1 / np.sqrt(q), 1 / np.sqrt(r)))
    for t, u in scalings:
        T, U = np.diag(t), np.diag(u)
        As, Bs, Qs, Rs, Ns = (A * (1 / t)[:, None]) * t[None, :], (B * (1 / t)[:, None]) * u[None, :], \
            T @ Q @ T, U @ R @ U, T @ N @ U
        for balanced in (True, False):
            try:
                Ss = la.solve_continuous_are(As, Bs, Qs, Rs, s=Ns, balanced=balanced)
            except (np.linalg.LinAlgError, ValueError):
                continue
            S = (Ss * (1 / t)[:, None]) * (1 / t)[None, :]
            K = np.linalg.solve(R, B.T @ S + N.T)
            if np.all(np.isfinite(S)) and np.all(np.linalg.eigvals(A - B @ K).real < 0):
                return S
    raise DesignError("the continuous Riccati equation has no numerically stabilizing solution by the Schur "
                      "method (ill-conditioned weights): rescale Q and R (e.g. Bryson's rule on the states' "
                      "ranges) so that their entries span fewer orders of magnitude")


def dlqr(A, B, Q, R, N=None):
    """Discrete LQR: K = (R + B' S B)^-1 (B' S A + N'), S from the DARE, E = eig(A - B K)."""
    A, B, Q, R = (np.atleast_2d(np.asarray(M, float)) for M in (A, B, Q, R))
    check_problem(A, B, Q, R, discrete=True)
    N = np.zeros((A.shape[0], B.shape[1])) if N is None else np.asarray(N, float)
    S = la.solve_discrete_are(A, B, Q, R, s=N)
    S, K = precise.refine_dare(A, B, Q, R, N, S)
    return K, S, precise.eigvals(A - precise.product(B, K))


def c2d(A, B, dt):
    """Exact zero-order-hold discretization."""
    n, k = B.shape
    E = precise.expm(np.block([[A, B], [np.zeros((k, n + k))]]) * dt)
    return E[:n, :n], E[:n, n:]


def c2d_lqr(A, B, Q, R, dt):
    """ZOH plant and the exactly sampled cost (Van Loan), as MATLAB's lqrd.

    Returns Ad, Bd, Qd, Rd, Nd such that the discrete cost sum x'Qd x + 2 x'Nd u + u'Rd u
    equals the continuous integral of x'Qx + u'Ru under the held input.
    """
    n, k = B.shape
    F = np.block([[A, B], [np.zeros((k, n + k))]])
    W = la.block_diag(Q, R)
    m = n + k
    E = precise.expm(np.block([[-F.T, W], [np.zeros((m, m)), F]]) * dt)
    Phi = E[m:, m:]
    Wd = precise.product(Phi.T, E[:m, m:])
    Wd = (Wd + Wd.T) / 2
    return Phi[:n, :n], Phi[:n, n:], Wd[:n, :n], Wd[n:, n:], Wd[:n, n:]


@dataclass(frozen=True)
class Design:
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    dt: float
    K: np.ndarray
    P: np.ndarray
    eig: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    K_discrete: np.ndarray
    P_discrete: np.ndarray
    eig_discrete: np.ndarray
    controllable: bool
    kalman_rank: int


def design(A, B, Q, R, dt) -> Design:
    K, P, E = lqr(A, B, Q, R)
    Ad, Bd, Qd, Rd, Nd = c2d_lqr(A, B, Q, R, dt)
    Kd, Pd, Ed = dlqr(Ad, Bd, Qd, Rd, Nd)
    return Design(A, B, Q, R, dt, K, P, E, Ad, Bd, Kd, Pd, Ed, is_controllable(A, B), kalman_rank(A, B))


def cap_derivative_gains(K: np.ndarray, n_coordinates: int, cap: float, coordinates=None) -> np.ndarray:
    """Paper 3.1.3 "reduced gains": |K_ij| <= cap on the velocity columns of ``coordinates``
    (indices; None: every coordinate), signs kept."""
    Kc = np.array(K, dtype=float)
    cols = [n_coordinates + i for i in (range(n_coordinates) if coordinates is None else coordinates)]
    Kc[:, cols] = np.clip(Kc[:, cols], -cap, cap)
    return Kc
