"""The symmetry lever of the physical limit (issue 23, section 4): where the model's mirror is
proven (symbolic.symmetry) and the recovery problem is invariant under it too, a recovery along
one direction mirrors into a recovery along the mirror direction, so only one of the two is
searched; the mirrored recovery is still judged by its own adaptive replay.
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass

import numpy as np
import sympy as sp

from modelgen.design.recovery import Recovery, RecoveryProblem
from modelgen.symbolic.symmetry import Mirror, mirror

_CACHE: "weakref.WeakKeyDictionary[RecoveryProblem, tuple]" = weakref.WeakKeyDictionary()
# the motor maps that keep the box |tau_i| <= limit: a swap, a sign change, both, neither
_MOTOR_MAPS = (((0, -1), (-1, 0)), ((0, 1), (1, 0)), ((-1, 0), (0, -1)), ((1, 0), (0, 1)))


@dataclass(frozen=True)
class ProblemMirror:
    """A recovery problem's mirror: states by ``model`` (symbolic.symmetry), motor torques by P."""
    model: Mirror
    P: np.ndarray
    index: tuple

    def direction(self, direction_deg: float) -> float:
        """The direction in (gamma0, phi0 - 90) of the mirror of an error along ``direction_deg``."""
        _, ig, ip = self.index
        a = np.radians(direction_deg)
        d = np.degrees(np.arctan2(self.model.q_sign[ip] * np.sin(a), self.model.q_sign[ig] * np.cos(a)))
        return float(round(d % 360.0, 9) % 360.0)


def problem_mirror(problem: RecoveryProblem) -> tuple[ProblemMirror | None, str | None]:
    """(the problem's mirror, None) or (None, why there is none): the model's proven mirror, the
    motor map P that realises it through the 5-bar, and every constraint, the start and the
    target invariant under it."""
    if problem not in _CACHE:
        _CACHE[problem] = _problem_mirror(problem)
    return _CACHE[problem]


def _problem_mirror(problem):
    model = problem.model
    m = mirror(model)
    if m is None:
        return None, f"model {model.name} declares no mirror"
    il, ig, ip = problem.index
    q = model.coordinates
    if (m.q_sign[il], m.q_offset[il]) != (1, 0.0):
        return None, "the mirror moves the leg length (the reach is not invariant)"
    hip = q[il] * sp.cos(q[ig])
    for what, e in (("hip height", hip), ("front height", hip + sp.Float(problem.body_length, 17) * sp.sin(q[ip]))):
        if sp.simplify(m.image(e) - e) != 0:
            return None, f"the mirror changes the body's {what}"
    if (m.q_sign[ip], m.q_offset[ip]) not in ((1, 0.0), (-1, float(np.pi))):
        return None, "the mirror does not keep |phi - 90 deg| (the pitch range)"
    t1, t2 = sp.symbols("tau1 tau2", real=True)
    F_tau = problem._leg.virtual_inputs(t1, t2, q[il])
    P = next((P for P in _MOTOR_MAPS
              if all(sp.simplify(e.subs({t1: P[0][0] * t1 + P[0][1] * t2, t2: P[1][0] * t1 + P[1][1] * t2},
                                        simultaneous=True) - s * e) == 0 for e, s in zip(F_tau, m.u_sign))), None)
    if P is None:
        return None, "no swap or sign change of the two motors realises the mirrored leg force and hip torque"
    P = np.array(P, float)
    S, cert = np.diag(m.state_sign), problem.certificate
    if (np.max(np.abs(S @ cert.P @ S - cert.P)) > 1e-9 * np.max(np.abs(cert.P))
            or np.max(np.abs(m.state(cert.x_ss) - cert.x_ss)) > 1e-9
            or np.max(np.abs(P @ problem.torque_eq - problem.torque_eq)) > 1e-9):
        return None, "the LQR's certified neighbourhood (or the equilibrium torque) is not mirror-invariant"
    return ProblemMirror(m, P, problem.index), None


def mirrored(problem: RecoveryProblem, rec: Recovery) -> Recovery:
    """The mirror image of a recovery, judged by its own adaptive replay (as every solve)."""
    pm, _ = problem_mirror(problem)
    x = pm.model.state(rec.x)
    out = Recovery(x[0], rec.feasible, rec.status, rec.iterations, rec.t.copy(), x, rec.torques @ pm.P.T,
                   problem.V(x[-1]), list(rec.attempts))
    return problem.verify(out)
