"""Keeping the toe's contact (issue 24): a law's motor torques projected, each tick, onto the
torques that keep the ground force inside the friction cone and above a normal-force floor.

At a state the ground force is affine in the motor torques, GRF = G tau + g0
(symbolic.contact, through the 5-bar's linear map from torques to virtual inputs), so the
admissible torques are a polygon: mu' GRF_y -+ GRF_x >= 0 with mu' = mu - margin,
GRF_y >= floor, |tau_i| <= the motor limit. The projection is the nearest polygon point (the
law's torque itself when it is inside), exact for two motors: the optimum is the torque, the
foot of its perpendicular on an edge, or a vertex. Measured with tools/recovery_tracking.py
(Python plant, ideal state): the upright LQR's strict-contact radius along 45 deg grows from
0.25 to 1.5 deg, a tracked recovery's from 5.5-6.0 to 5.0-6.5 deg.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from modelgen.errors import InputError
from modelgen.symbolic.contact import toe_force


@dataclass(frozen=True)
class ContactLimits:
    mu: float              # the floor's friction coefficient
    margin: float          # kept off the cone's edge: the cone used is mu - margin
    floor: float           # N: the least normal force kept
    torque: float          # N m: each motor's limit

    def __post_init__(self):
        if not (0 <= self.margin < self.mu and self.floor >= 0 and self.torque > 0):
            raise InputError(f"contact limits need 0 <= margin < mu, floor >= 0 and a positive torque limit "
                             f"(got mu {self.mu!r}, margin {self.margin!r}, floor {self.floor!r}, "
                             f"torque {self.torque!r})")


def admissible_rows(G, g0, limits: ContactLimits):
    """(A, b) with A tau <= b the torques keeping the contact: G (2, 2) and g0 (2,) the ground
    force's map from the motor torques at this state."""
    G, g0 = np.asarray(G, float), np.asarray(g0, float)
    m = limits.mu - limits.margin
    A = np.array([G[0] - m * G[1], -G[0] - m * G[1], -G[1], [1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    b = np.array([m * g0[1] - g0[0], m * g0[1] + g0[0], g0[1] - limits.floor] + [limits.torque] * 4)
    return A, b


def project(tau, A, b, tol: float = 1e-9):
    """(the point of {A t <= b} nearest tau, True), or (None, False) when the set is empty."""
    tau = np.asarray(tau, float)
    # to rounding, relative to each row's terms (a vertex lies on two rows exactly)
    inside = lambda t: bool(np.all(A @ t <= b + tol * (1.0 + np.abs(b) + np.abs(A) @ np.abs(t))))
    if inside(tau):
        return tau, True
    best, best_d = None, np.inf
    for i, a in enumerate(A):
        aa = a @ a
        cands = [tau - (a @ tau - b[i]) / aa * a] if aa > 0 else []
        for j in range(i + 1, len(A)):
            M = np.array([a, A[j]])
            if abs(np.linalg.det(M)) > 1e-12 * (1.0 + aa + A[j] @ A[j]):
                cands.append(np.linalg.solve(M, b[[i, j]]))
        for c in cands:
            d = float(np.sum((c - tau) ** 2))
            if d < best_d and inside(c):
                best, best_d = c, d
    return (best, True) if best is not None else (None, False)


def contact_limits(model, config, x_eq, u_eq) -> ContactLimits | None:
    """The [contact] table's limits, checked at the equilibrium: the upright stance must keep the
    contact strictly (else the step would move the holding torque itself)."""
    c = config.contact
    if c is None:
        return None
    limits = ContactLimits(c.mu, c.margin, c.normal_floor, config.motor_torque_limit)
    gx, gy = toe_force(model).force(x_eq, u_eq, dict(config.parameters))
    if not (gy > c.normal_floor and abs(gx) < (c.mu - c.margin) * gy):
        raise InputError(f"{config.source}: [contact] is not kept at the equilibrium itself (GRF = ({gx:.4g}, "
                         f"{gy:.4g}) N against normal_floor {c.normal_floor:g} N, mu - margin = "
                         f"{c.mu - c.margin:g}): lower 'contact.normal_floor' or 'contact.margin'")
    return limits


def ground_force_in_torques(model, values: dict, x, motor_map: np.ndarray):
    """(G, g0) with GRF = G tau + g0 at state x, tau the per-leg motor torques; ``motor_map`` M
    gives the torques of the virtual inputs, tau = M u (both legs alike)."""
    G_u, g0 = toe_force(model)(x, values)
    return G_u @ np.linalg.inv(motor_map), g0

