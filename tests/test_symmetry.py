"""A model's mirror symmetry (symbolic.symmetry): proven from the Lagrangian, checked here against
the derived equations of motion and CasADi's forward dynamics, and refused when it is false."""
import dataclasses

import numpy as np
import pytest
import sympy as sp

from modelgen.config import builtin
from modelgen.errors import ModelError
from modelgen.symbolic import models
from modelgen.symbolic.mechanics import derive, is_zero
from modelgen.symbolic.models import minitaur as mt
from modelgen.symbolic.numerics import casadi_model
from modelgen.symbolic.symmetry import mirror


def test_the_minitaur_mirror_is_proven_and_maps_the_equations_of_motion():
    model = models.get("minitaur")
    m = mirror(model)
    assert m.q_sign == (1, -1, -1) and m.q_offset == (0.0, 0.0, pytest.approx(np.pi)) and m.u_sign == (1, -1)
    # independent of the proof's route (invariance of L and P): the residual M q'' + h - Q of the
    # mirrored motion is S times the residual of the motion, entry by entry
    eom = derive(model)
    qdd = model.accelerations
    sub = {mt.gamma: -mt.gamma, mt.phi: sp.pi - mt.phi, mt.tau: -mt.tau}
    sub.update({v: s * v for v, s in zip(model.velocities + qdd, m.q_sign * 2)})
    r = eom.residual
    for i, s in enumerate(m.q_sign):
        assert is_zero(r[i].subs(sub, simultaneous=True) - s * r[i]) == 0, i


def test_the_mirror_holds_on_the_numeric_dynamics():
    """CasADi's forward dynamics (built from the same sympy source, evaluated numerically):
    f(mirror x, mirror u) = S f(x, u) at random states and inputs away from the equilibrium."""
    model, cfg = models.get("minitaur"), builtin("minitaur")
    m, cm = mirror(model), casadi_model(model)
    p = [cfg.parameters[k] for k in cm.parameter_names]
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(20):
        x = np.r_[rng.uniform(0.12, 0.28), rng.uniform(-1, 1), rng.uniform(0.5, 2.6), rng.normal(size=3)]
        u = rng.normal(size=2) * (20.0, 2.0)
        a = np.array(cm.forward_dynamics(x, u, p)).ravel()
        b = np.array(cm.forward_dynamics(m.state(x), m.inputs(u), p)).ravel()
        assert np.linalg.norm(a) > 1.0   # not a trivial sample
        worst = max(worst, np.max(np.abs(b - m.state_sign * a)) / np.max(np.abs(a)))
    assert worst < 1e-12   # measured 1e-16 (round-off); a wrong sign anywhere is O(1)


@pytest.mark.parametrize("decl, what", [
    ({mt.gamma: -mt.gamma, mt.tau: -mt.tau}, "Lagrangian"),                       # phi left: the body does not mirror
    ({mt.gamma: -mt.gamma, mt.phi: sp.pi - mt.phi}, "input power"),               # tau left unmirrored
    ({mt.gamma: -mt.gamma, mt.phi: -mt.phi, mt.tau: -mt.tau}, "Lagrangian"),      # the wrong reflection of phi
])
def test_a_declared_mirror_that_is_not_a_symmetry_is_refused(decl, what):
    model = dataclasses.replace(models.get("minitaur"), extras={**models.get("minitaur").extras, "mirror": decl})
    with pytest.raises(ModelError, match=f"not a symmetry: its {what} changes"):
        mirror(model)


def test_a_mirror_that_is_not_a_reflection_is_refused():
    model = models.get("minitaur")
    for decl in ({mt.gamma: 2 * mt.gamma}, {mt.gamma: -mt.gamma + mt.L}, {mt.m: -mt.m}):
        bad = dataclasses.replace(model, extras={**model.extras, "mirror": decl})
        with pytest.raises(ModelError, match="mirror"):
            mirror(bad)
    assert mirror(models.get("acrobot")) is None   # declares none
