"""The controller step's plausibility window ([safety] window): per measured input, the band a
reading must lie in before anything reads it. One function, used by the header (codegen) and the
step's Python reference alike."""
from __future__ import annotations

import numpy as np

from modelgen.symbolic.kinematics import FiveBarLeg


def window_bounds(model, config, x_eq, safety):
    """(lo, hi) of the plausibility window per measured input, or None: the safety.window
    half-widths about the inputs' upright values (the motor angles of the equilibrium stance)."""
    if safety.window is None:
        return None
    n = len(model.coordinates)
    if model.extras.get("leg"):
        leg = FiveBarLeg(*(config.parameters[k] for k in model.extras["leg"]))
        th = np.ravel(leg.inverse_numeric(x_eq[0], x_eq[1], x_eq[2]))
        center = np.r_[th, np.asarray(x_eq[2:n], float)]
    else:
        center = np.asarray(x_eq[:n], float)
    return center - safety.window, center + safety.window
