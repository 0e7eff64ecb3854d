"""The sampled closed loop a header runs: the true linearized plant under zero-order hold at the
loop rate, closed through the header's own estimator and gains (issue 20, section 2).

The plain check Ad - Bd K assumes the law sees the state. The controller step does not: it sees
the measured coordinates (and the gyro's rate) and estimates the rest with the [estimator] kind
the header holds. Each kind's tick is written here as a linear map of deviations from upright,
the step's arithmetic with its constants (rounded as the header has them):

- differences: v <- v + a ((q - q_prev) / dt - v), q_prev <- q; the law sees (q, v);
- gyro: the pitch by the complementary filter phi_est <- b (phi_est + (gyro + gyro_prev) dt / 2)
  + (1 - b) phi_imu, gamma_est = beta + phi_est (beta = gamma - phi from the encoders), and the
  rates of (l, gamma_est, phi_est) by the filtered differences above;
- kalman: x+ = x- + L (y - C x-), the law on x+, x-_next = Ad x+ + Bd u.

For the stance model the motor torques are formed at the estimated leg length and act through
the true one, so a leg-length estimate that differs from the truth changes the force delivered
(by dV/dl M u_eq per metre); the estimators that read l from the encoders have no such term.
The slew limit and the clamps are left out (the loop is linearized where no limit binds).
The loop's matrix is assembled column by column by applying the linear tick to unit vectors, so
it holds exactly the operations of the tick.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import sympy as sp

from modelgen.design import precise
from modelgen.symbolic.kinematics import FiveBarLeg


@dataclass(frozen=True)
class EstimatorDynamics:
    """What the loop check needs of a controller step (the attribute names of
    codegen.reference.StepDesign, which also qualifies)."""
    estimator: str         # config.Estimator.kind
    x_eq: np.ndarray
    u_eq: np.ndarray
    K: np.ndarray          # the gains the header holds
    alpha: float           # filtered differences: dt / (tau + dt)
    rate: float            # 1 / dt
    pitch_b: float = 0.0   # gyro: the complementary filter's weight tau / (tau + dt)
    kf: object = None      # kalman: design.estimator.KalmanDesign as the header holds it
    leg: object = None     # kinematics.FiveBarLeg with numbers, or None
    legs: int = 1

    @property
    def n(self) -> int:
        return len(self.x_eq) // 2


def estimator_dynamics(model, config, K, x_eq, u_eq, kf=None) -> EstimatorDynamics:
    """The estimator ``config``'s header runs, with gains ``K`` at (x_eq, u_eq)."""
    leg = None
    if model.extras.get("leg"):
        leg = FiveBarLeg(*(config.parameters[k] for k in model.extras["leg"]))
    est = config.estimator
    dt = config.dt
    return EstimatorDynamics(est.kind, np.asarray(x_eq, float), np.asarray(u_eq, float), np.asarray(K, float),
                             dt / (config.velocity_filter_tau + dt), 1.0 / dt,
                             est.pitch_filter_tau / (est.pitch_filter_tau + dt) if est.kind == "gyro" else 0.0,
                             kf, leg, config.legs or 1)


@dataclass(frozen=True)
class LoopCheck:
    estimator: str
    spectral_radius: float
    eigenvalues: np.ndarray
    n_states: int          # plant + estimator memory

    @property
    def stable(self) -> bool:
        return bool(self.spectral_radius < 1)


@lru_cache(maxsize=None)
def _dV_dl(L1: float, L2: float, legs: int):
    """d(F, tau)/dl at fixed motor torques, (tau1, tau2, l) -> 2 numbers: the 5-bar's eq. 5-6
    differentiated once per geometry (sympy, then numpy)."""
    leg = FiveBarLeg(sp.Float(L1, 53), sp.Float(L2, 53))
    t1, t2, l = sp.symbols("tau1 tau2 l", real=True)
    V = sp.Matrix([legs * e for e in leg.virtual_inputs(t1, t2, l)])
    return sp.lambdify([t1, t2, l], list(V.diff(l)), "numpy")


def length_coupling(step, u_eq) -> np.ndarray:
    """d(F, tau) delivered / d(l_true - l_est) at upright: the torques the step forms for u_eq at
    the estimated l, delivered through the true l (zero for a model without the 5-bar leg)."""
    if step.leg is None:
        return np.zeros(len(u_eq))
    l0 = float(step.x_eq[0])
    M = np.array([np.ravel(step.leg.motor_torques_numeric(F, tau, l0, legs=step.legs))
                  for F, tau in ((1.0, 0.0), (0.0, 1.0))]).T
    mt = M @ np.asarray(u_eq, float)
    dV = _dV_dl(float(step.leg.L1), float(step.leg.L2), int(step.legs))
    return np.array([float(v) for v in dV(float(mt[0]), float(mt[1]), l0)])


def _tick(step, Ad, Bd, K, coupling):
    """The linear tick as a function of the stacked (plant deviation, estimator memory) vector,
    and the memory's size."""
    n = step.n
    nx = 2 * n
    a, r, dt = step.alpha, step.rate, 1.0 / step.rate
    kind = step.estimator
    if kind == "kalman":
        kf = step.kf
        nz = kf.Ad.shape[0]

        def tick(s):
            x, xm = s[:nx], s[nx:]
            y = kf.C[:, :nx] @ x          # (l, beta, phi, phi'): the true gyro bias is 0 here
            xp = xm + kf.L @ (y - kf.C @ xm)
            u = -K @ xp[:nx]
            x1 = Ad @ x + Bd @ (u + coupling * (x[0] - xp[0]))
            return np.concatenate([x1, kf.Ad @ xp + kf.Bd @ u])
        return tick, nz
    if kind == "gyro":
        b = step.pitch_b

        def tick(s):
            x, qp, v, g_prev = s[:nx], s[nx:nx + n], s[nx + n:nx + 2 * n], s[nx + 2 * n]
            beta, phi, gyro = x[1] - x[2], x[2], x[n + 2]
            pe = b * (qp[2] + (gyro + g_prev) * (0.5 * dt)) + (1 - b) * phi
            q = np.array([x[0], beta + pe, pe])
            v = v + a * ((q - qp) * r - v)
            x1 = Ad @ x + Bd @ (-K @ np.concatenate([q, v]))
            return np.concatenate([x1, q, v, [gyro]])
        return tick, 2 * n + 1

    def tick(s):
        x, qp, v = s[:nx], s[nx:nx + n], s[nx + n:]
        q = x[:n]
        v = v + a * ((q - qp) * r - v)
        x1 = Ad @ x + Bd @ (-K @ np.concatenate([q, v]))
        return np.concatenate([x1, q, v])
    return tick, 2 * n


def loop_matrix(step, Ad, Bd, K=None, u_eq=None) -> np.ndarray:
    """The closed loop's one-tick matrix on (plant deviation, estimator memory). ``K``, ``u_eq``:
    the law's (default the step's; a schedule passes its interpolated ones)."""
    K = step.K if K is None else np.asarray(K, float)
    u_eq = step.u_eq if u_eq is None else u_eq
    coupling = length_coupling(step, u_eq) if step.estimator == "kalman" else np.zeros(len(u_eq))
    tick, nz = _tick(step, np.asarray(Ad, float), np.asarray(Bd, float), K, coupling)
    N = len(step.x_eq) + nz
    return np.column_stack([tick(e) for e in np.eye(N)])


def check_loop(step, Ad, Bd, K=None, u_eq=None) -> LoopCheck:
    A = loop_matrix(step, Ad, Bd, K, u_eq)
    eig = np.linalg.eigvals(A)
    return LoopCheck(step.estimator, precise.spectral_radius(A), eig, A.shape[0])
