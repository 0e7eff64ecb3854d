"""What a recovery of the physical-limit problem (design.recovery) may do, the admissible set,
and the discretisation's knobs it is solved with, the method."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from modelgen.errors import InputError


@dataclass(frozen=True)
class AdmissibleSet:
    """What a recovery may do: contact, reach, clearance, pitch. ``permissive`` is the set of
    issue 12 (body above the ground, any pitch); ``conservative`` one a robot owner would accept."""
    name: str = "permissive"
    mu: float = 0.8                  # friction coefficient at the toe (minitaur.md: assumed)
    reach_margin: float = 0.005      # m inside the 5-bar's reach (|L2 - L1|, L1 + L2)
    body_clearance: float = 0.0      # m: hip and front end of the body at least this high
    normal_floor: float = 0.0        # N: the toe's normal force at least this
    max_pitch_deg: float | None = None  # |phi - 90 deg| at most this (None: any pitch)

    def text(self, cfg) -> str:
        L1, L2 = cfg.parameters["L1"], cfg.parameters["L2"]
        pitch = "any pitch" if self.max_pitch_deg is None else f"|phi - 90 deg| <= {self.max_pitch_deg:g} deg"
        return (f"{self.name}: point toe pinned at the origin while GRF_y >= {self.normal_floor:g} N and |GRF_x| <= "
                f"{self.mu:g} GRF_y, leg length in [{abs(L2 - L1) + self.reach_margin:g}, "
                f"{L1 + L2 - self.reach_margin:g}] m (reach minus {self.reach_margin * 1000:g} mm), hip and body front "
                f"end at height >= {self.body_clearance:g} m, {pitch}, |tau_i| <= {cfg.motor_torque_limit:g} N m per "
                "hip motor; imposed at every RK4 step (both ends) and verified on an adaptive replay")


PERMISSIVE = AdmissibleSet()
# a robot owner's set: the body stays within 45 deg of upright and 5 cm clear of the floor, the
# toe keeps 5 N (about a tenth of the 5 kg robot's weight) of load
CONSERVATIVE = AdmissibleSet("conservative", body_clearance=0.05, normal_floor=5.0, max_pitch_deg=45.0)
ADMISSIBLE_SETS = {s.name: s for s in (PERMISSIVE, CONSERVATIVE)}


@dataclass(frozen=True)
class Method:
    """The discretisation's knobs, each of which the converged limit must not depend on."""
    horizon: float = 1.0             # s
    control_interval: float = 0.02   # s: piecewise-constant torques
    step: float = 0.005              # s: RK4 step, a state node at each

    @property
    def intervals(self) -> int:
        return _ratio(self.horizon, self.control_interval, "horizon", "control_interval")

    @property
    def substeps(self) -> int:
        return _ratio(self.control_interval, self.step, "control_interval", "step")

    def text(self) -> str:
        return (f"horizon {self.horizon:g} s, torques piecewise constant over {self.control_interval * 1000:g} ms, "
                f"RK4 at {self.step * 1000:g} ms with a state node at every step")


def _ratio(a: float, b: float, na: str, nb: str) -> int:
    if not (np.isfinite(a) and np.isfinite(b) and a > 0 and b > 0):
        raise InputError(f"the recovery method's {na} and {nb} must be positive, finite seconds (got {a!r}, {b!r})")
    n = round(a / b)
    if n < 1 or abs(n * b - a) > 1e-9 * a:
        raise InputError(f"the recovery method's {na} ({a:g} s) is not a whole number of {nb}s ({b:g} s)")
    return int(n)
