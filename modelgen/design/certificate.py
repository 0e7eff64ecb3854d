"""The "converged" set: a Lyapunov level set of the sampled loop the header runs on the true
plant, around its steady state."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_lyapunov

from modelgen.design import lqr
from modelgen.errors import InputError
from modelgen.symbolic.kinematics import FiveBarLeg
from modelgen.symbolic.numerics import casadi_model

CONVERGED_LEVEL = 0.25  # converged: V <= this fraction of the largest unsaturated LQR level, for settle_time


@dataclass(frozen=True)
class Certificate:
    """Where a run counts as converged: V(x) = (x - x_ss)' P (x - x_ss) <= level, with x_ss the
    closed loop's equilibrium on the true plant, P the Lyapunov matrix of its sampled
    linearization (A_cl' P A_cl - P = -(Q + K' R K)) and level = CONVERGED_LEVEL times the
    largest level on which the linear law stays inside the input and motor limits. level < 0:
    the sampled loop is linearly unstable (or x_ss not found): no run can converge."""
    x_ss: np.ndarray
    P: np.ndarray
    level: float
    spectral_radius: float


def certificate(model, design, true: dict) -> Certificate:
    """``model``: the plant (its parameters ``true``); ``design``: the controller's
    (design.controller.ControllerDesign): its gains as the header holds them."""
    from scipy.optimize import fsolve  # 0.2 s to import; a build never needs it

    cfg, K, x_eq, u_eq = design.config, design.gains, design.x_eq, design.u_eq
    n, nx = len(model.coordinates), len(x_eq)
    cm = casadi_model(model)
    p = [true[k] for k in cm.parameter_names]
    f = lambda x, u: np.array(cm.forward_dynamics(x, u, p)).ravel()
    leg = model.extras.get("leg")
    if leg:
        # What the firmware sees and delivers: the true motor angles read through the nominal
        # 5-bar, its motor torques through the true 5-bar (a link-length error biases both).
        nominal, real = (FiveBarLeg(*(vals[k] for k in leg)) for vals in (cfg.parameters, true))
        legs = cfg.legs or 1

        def commands(x):
            th = np.ravel(real.inverse_numeric(x[0], x[1], x[2]))
            lm, gm = (float(v) for v in nominal.forward_numeric(th[0], th[1], x[2]))
            u = u_eq - K @ (np.r_[lm, gm, x[2:n], x[n:]] - x_eq)
            mt = np.ravel(nominal.motor_torques_numeric(u[0], u[1], lm, legs=legs))
            return u, mt, np.ravel(real.virtual_inputs_numeric(mt[0], mt[1], x[0])) * legs
    else:
        def commands(x):
            u = u_eq - K @ (x - x_eq)
            return u, np.zeros(0), u
    accel = lambda q: f(np.r_[q, np.zeros(n)], commands(np.r_[q, np.zeros(n)])[2])[n:]
    fail = Certificate(x_eq, np.eye(nx), -1.0, float("nan"))
    try:
        q_ss, _, ier, _ = fsolve(accel, x_eq[:n], full_output=True, xtol=1e-13)
        x_ss = np.r_[q_ss, np.zeros(n)]
        if ier != 1 or not np.all(np.isfinite(x_ss)) or np.max(np.abs(accel(q_ss))) > 1e-8:
            return fail
        u_ss, mt_ss, ua_ss = commands(x_ss)
    except InputError:  # the root solve left the leg's reach
        return fail
    h = 1e-6
    jac = lambda g, m: np.column_stack([(g(x_ss + h * e)[m] - g(x_ss - h * e)[m]) / (2 * h) for e in np.eye(nx)])
    J_u, J_mt, J_app = jac(commands, 0), jac(commands, 1), jac(commands, 2)
    A = np.column_stack([(f(x_ss + h * e, ua_ss) - f(x_ss - h * e, ua_ss)) / (2 * h) for e in np.eye(nx)])
    B = np.column_stack([(f(x_ss, ua_ss + h * e) - f(x_ss, ua_ss - h * e)) / (2 * h) for e in np.eye(len(u_eq))])
    Ad, Bd = lqr.c2d(A, B, cfg.dt)
    A_cl = Ad + Bd @ J_app
    rho = float(np.max(np.abs(np.linalg.eigvals(A_cl))))
    if not rho < 1:
        return Certificate(x_ss, np.eye(nx), -1.0, rho)
    try:
        P = solve_discrete_lyapunov(A_cl.T, cfg.Q + J_app.T @ cfg.R @ J_app)
        P = (P + P.T) / 2
        Pinv = np.linalg.inv(P)
    except (np.linalg.LinAlgError, ValueError):  # a user model's loop with no usable certificate
        return Certificate(x_ss, np.eye(nx), -1.0, rho)
    rows, room = list(J_u), list(np.minimum(cfg.u_max - u_ss, u_ss - cfg.u_min))
    if leg and cfg.motor_torque_limit:
        rows += list(J_mt)
        room += list(cfg.motor_torque_limit - np.abs(mt_ss))
    levels = [r ** 2 / float(k @ Pinv @ k) for k, r in zip(rows, room) if float(k @ Pinv @ k) > 0]
    if not levels or min(room) <= 0:
        return Certificate(x_ss, P, -1.0, rho)
    return Certificate(x_ss, P, CONVERGED_LEVEL * min(levels), rho)
