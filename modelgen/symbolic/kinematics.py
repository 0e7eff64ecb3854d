"""Symmetric 5-bar leg (paper section 2.1, eq. 1-6).

Two hip motors at angles theta1, theta2 (w.r.t. the body) drive upper links L1;
lower links L2 meet at the toe. The virtual leg has length l and angle gamma
from the vertical through the hip.

Convention for the motor-angle zero. The paper's eq. 2 and eq. 3-4 disagree by
pi/2 in the mean angle (theta1 + theta2)/2; we keep eq. 3-4 and correct eq. 2:

    (theta1 + theta2)/2 = pi/2 - (gamma - phi)      (so gamma = pi/2 - mean + phi)
    (theta2 - theta1)/2 = acos((l^2 + L1^2 - L2^2) / (2 L1 l))

i.e. motor angles are measured clockwise from the body's hip-to-hip axis (seen
with the body axis to the right); in upright stance (gamma = 0, phi = pi/2) the
mean motor angle is pi, the leg pointing straight down the body axis.
Virtual inputs (eq. 5-6) satisfy F l' + tau beta' = -(tau1 theta1' + tau2 theta2'),
the paper's sign convention, with beta = gamma - phi.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
import sympy as sp

from modelgen.errors import InputError


class KinematicsError(InputError):
    """A configuration outside the leg's reach or an impossible leg geometry."""


_l, _gamma, _phi, _theta1, _theta2 = sp.symbols("l gamma phi theta1 theta2", real=True)
_tau1, _tau2, _F, _tau = sp.symbols("tau1 tau2 F tau", real=True)


@dataclass(frozen=True)
class FiveBarLeg:
    L1: sp.Expr = sp.Symbol("L1", positive=True)
    L2: sp.Expr = sp.Symbol("L2", positive=True)

    # -- symbolic maps (single source for the numeric ones and the C code) --
    def half_difference(self, l):
        """(theta2 - theta1)/2 as a function of leg length (law of cosines)."""
        return sp.acos((l**2 + self.L1**2 - self.L2**2) / (2 * self.L1 * l))

    def forward(self, theta1, theta2, phi):
        """(l, gamma) from motor angles and body pitch: eq. 1, and eq. 2 corrected by pi/2."""
        half = (theta2 - theta1) / 2
        l = self.L1 * sp.cos(half) + sp.sqrt(self.L2**2 - self.L1**2 * sp.sin(half) ** 2)
        gamma = sp.pi / 2 - (theta1 + theta2) / 2 + phi
        return l, gamma

    def inverse(self, l, gamma, phi):
        """(theta1, theta2) from leg length, leg angle and pitch: eq. 3-4."""
        a = self.half_difference(l)
        return sp.pi / 2 - (gamma - phi) - a, sp.pi / 2 - (gamma - phi) + a

    def motor_jacobian(self, l):
        """d(theta1, theta2)/d(l, beta) as [[dth1/dl, dth1/dbeta], [dth2/dl, dth2/dbeta]]."""
        beta = sp.Symbol("beta", real=True)
        th = self.inverse(_l, beta, 0)  # gamma - phi = beta
        J = sp.Matrix(th).jacobian(sp.Matrix([_l, beta]))
        return J.subs(_l, l)

    def virtual_inputs(self, tau1, tau2, l):
        """(F, tau) from motor torques, eq. 5-6 (paper's signs)."""
        J = self.motor_jacobian(l)
        F = -J[0, 0] * tau1 - J[1, 0] * tau2
        tau = -J[0, 1] * tau1 - J[1, 1] * tau2
        return F, tau

    def motor_torques(self, F, tau, l, legs: int = 1):
        """(tau1, tau2) per leg realising virtual (F, tau) shared equally by ``legs`` legs.

        With dth1/dbeta = dth2/dbeta = -1 and dth2/dl = -dth1/dl = -k, eq. 5-6 give
        F = -k (tau1 - tau2), tau = tau1 + tau2: a closed-form 2x2 inverse.
        """
        J = self.motor_jacobian(l)
        assert J[0, 1] == J[1, 1] == -1 and sp.expand(J[0, 0] + J[1, 0]) == 0
        k = J[0, 0]
        F_leg, tau_leg = F / legs, tau / legs
        return (tau_leg - F_leg / k) / 2, (tau_leg + F_leg / k) / 2

    # -- numeric maps with range checks --
    def _values(self):
        try:
            L1, L2 = float(self.L1), float(self.L2)
        except TypeError:
            raise KinematicsError("leg link lengths L1, L2 must be numbers for numeric kinematics") from None
        check_geometry(L1, L2)
        return L1, L2

    @cached_property
    def _numeric(self):
        return _numeric_maps(*self._values())

    def check_length(self, l):
        L1, L2 = self._values()
        l = np.asarray(l, dtype=float)
        if not np.all((l > L2 - L1) & (l < L1 + L2)):
            bad = l[~((l > L2 - L1) & (l < L1 + L2))].ravel()[0] if l.ndim else float(l)
            raise KinematicsError(f"leg length l = {bad:g} m outside the reach ({L2 - L1:g}, {L1 + L2:g}) m "
                                  f"of L1 = {L1:g}, L2 = {L2:g}")

    def forward_numeric(self, theta1, theta2, phi):
        _, _, fwd, *_ = self._numeric
        half = (np.asarray(theta2, float) - np.asarray(theta1, float)) / 2
        if not np.all((half > 0) & (half < np.pi)):
            raise KinematicsError("motor angles out of range: (theta2 - theta1)/2 must lie in (0, pi)")
        return tuple(np.asarray(v, float) for v in fwd(theta1, theta2, phi))

    def inverse_numeric(self, l, gamma, phi):
        self.check_length(l)
        return tuple(np.asarray(v, float) for v in self._numeric[3](l, gamma, phi))

    def virtual_inputs_numeric(self, tau1, tau2, l):
        self.check_length(l)
        return tuple(np.asarray(v, float) for v in self._numeric[4](tau1, tau2, l))

    def motor_torques_numeric(self, F, tau, l, legs: int = 1):
        self.check_length(l)
        t1, t2 = self._numeric[5](np.asarray(F, float) / legs, np.asarray(tau, float) / legs, l)
        return np.asarray(t1, float), np.asarray(t2, float)


@lru_cache(maxsize=64)
def _numeric_maps(L1: float, L2: float):
    """The numeric 5-bar maps for one geometry, lambdified once per process (every leg object
    with these lengths shares them)."""
    leg = FiveBarLeg(sp.Float(L1), sp.Float(L2))
    fwd = sp.lambdify((_theta1, _theta2, _phi), leg.forward(_theta1, _theta2, _phi), "numpy")
    inv = sp.lambdify((_l, _gamma, _phi), leg.inverse(_l, _gamma, _phi), "numpy")
    virt = sp.lambdify((_tau1, _tau2, _l), leg.virtual_inputs(_tau1, _tau2, _l), "numpy")
    motor = sp.lambdify((_F, _tau, _l), leg.motor_torques(_F, _tau, _l), "numpy")
    return L1, L2, fwd, inv, virt, motor


def check_geometry(L1: float, L2: float) -> None:
    if not (L1 > 0 and L2 > 0):
        raise KinematicsError(f"leg links must be positive: L1 = {L1:g}, L2 = {L2:g}")
    if L2 <= L1:
        raise KinematicsError(f"5-bar leg needs L2 > L1 (got L1 = {L1:g}, L2 = {L2:g}): "
                              "the leg-length map is undefined")
