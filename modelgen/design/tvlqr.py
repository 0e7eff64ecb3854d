"""Time-varying LQR along a trajectory (issue 24: tracking the physical limit's recoveries).

Discrete time, as the firmware runs it: along a nominal (x_k, u_k), k = 0..N, of a sampled plant
x_{k+1} = F(x_k, u_k) with its input held over each tick, the deviations obey
dx_{k+1} = A_k dx_k + B_k du_k to first order, A_k = dF/dx, B_k = dF/du at (x_k, u_k). The law
du_k = -K_k dx_k minimising sum_k (dx' Q dx + 2 dx' N du + du' R du) + dx_N' S_N dx_N comes from
the backward Riccati recursion

    K_k = (R + B_k' S_{k+1} B_k)^-1 (B_k' S_{k+1} A_k + N'),
    S_k = Q + A_k' S_{k+1} A_k - (A_k' S_{k+1} B_k + N) K_k,

and x' S_0 x is the cost-to-go of the law from x. With S_N the upright LQR's DARE solution the
law hands over to the LQR at the end: on a constant trajectory at the equilibrium it *is* the
LQR at every k (tested against scipy's DARE).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from modelgen.design.lqr import DesignError


@dataclass(frozen=True)
class TVLQR:
    K: np.ndarray   # (N, m, n): the gain of tick k
    S: np.ndarray   # (N + 1, n, n): the cost-to-go matrix at tick k (S[N] the terminal)


def tvlqr(A, B, Q, R, S_N, N=None) -> TVLQR:
    """The gains along (A_k, B_k), k = 0..N-1, with stage weights Q, R (cross term N) and the
    terminal S_N. The stage Hessian R + B' S B must stay positive definite (refused otherwise)."""
    A, B = np.asarray(A, float), np.asarray(B, float)
    if A.ndim != 3 or B.ndim != 3 or len(A) != len(B) or A.shape[1:] != (A.shape[1], A.shape[1]) \
            or B.shape[1] != A.shape[1]:
        raise DesignError(f"tvlqr: A must be (N, n, n) and B (N, n, m) with the same N (got {A.shape}, {B.shape})")
    steps, n, m = A.shape[0], A.shape[1], B.shape[2]
    Q, R, S = np.asarray(Q, float), np.asarray(R, float), np.asarray(S_N, float)
    N = np.zeros((n, m)) if N is None else np.asarray(N, float)
    K, Ss = np.empty((steps, m, n)), np.empty((steps + 1, n, n))
    Ss[steps] = S
    for k in range(steps - 1, -1, -1):
        Ak, Bk = A[k], B[k]
        SB = S @ Bk
        H = R + Bk.T @ SB
        try:
            c = np.linalg.cholesky((H + H.T) / 2)
        except np.linalg.LinAlgError:
            raise DesignError(f"tvlqr: the stage Hessian R + B' S B is not positive definite at tick {k}") from None
        K[k] = np.linalg.solve(c.T, np.linalg.solve(c, SB.T @ Ak + N.T))
        S = Q + Ak.T @ S @ Ak - (Ak.T @ SB + N) @ K[k]
        Ss[k] = S = (S + S.T) / 2
    return TVLQR(K, Ss)


def linearize_along(step, x, u):
    """(A_k, B_k) of the sampled plant ``step(x, u) -> x_next`` (a CasADi Function) along the
    nominal states x (N + 1, n) and inputs u (N, m), by CasADi's exact derivatives."""
    import casadi as ca

    xs, us = ca.SX.sym("x", step.size1_in(0)), ca.SX.sym("u", step.size1_in(1))
    y = step(xs, us)
    jac = ca.Function("step_jacobians", [xs, us], [ca.jacobian(y, xs), ca.jacobian(y, us)])
    steps = len(u)
    A, B = jac.map(steps)(np.asarray(x, float)[:steps].T, np.asarray(u, float).T)
    n, m = step.size1_in(0), step.size1_in(1)
    A = np.array(A).reshape(n, steps, n).transpose(1, 0, 2)
    B = np.array(B).reshape(n, steps, m).transpose(1, 0, 2)
    return A, B
