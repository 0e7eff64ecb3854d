"""Minitaur in bipedal stance with massive 5-bar legs: the paper's model (minitaur.py) plus
the links of both hind legs. Per leg: two upper links L1 (mass m_u each) from the hip to the
knees, two lower links L2 (mass m_l each) from the knees to the toe; thin rods (inertia
m ell^2 / 12 about their middles; the URDF's link inertias are placeholders). The knees
follow from (l, gamma, phi) in closed form (paper eq. 3-4), so the coordinates stay
(l, gamma, phi) and the inputs (F, tau): the virtual leg's power is the motors' power
(eq. 5-6) whatever the links weigh. With m_u = m_l = 0 the equations are the massless
model's (`modelgen verify` checks it symbolically).

The knee angles are written through two named functions of l, the half angle at the hip
a(l) (eq. 3-4) and the angle at the toe b(l), both from the law of cosines, so the energies
stay trig polynomials while deriving; their closed forms go in afterwards.
"""
import dataclasses

import sympy as sp

from modelgen.symbolic.model import Model, Parameter, dot, explicit, time_derivative
from modelgen.symbolic.models import minitaur
from modelgen.symbolic.models.minitaur import L1, L2, F, I_b, L, delta, g, gamma, l, m, phi, tau

m_u, m_l = sp.symbols("m_u m_l", nonnegative=True)
LEGS = 2  # both hind legs, in parallel, moving together

a = sp.Function("a")(l)  # hip -> knee against hip -> toe: (theta2 - theta1) / 2 of eq. 3-4
b = sp.Function("b")(l)  # toe -> knee against toe -> hip
definitions = ((a, sp.acos((l**2 + L1**2 - L2**2) / (2 * L1 * l))),
               (b, sp.acos((l**2 + L2**2 - L1**2) / (2 * L2 * l))))

coordinates = (l, gamma, phi)
hip = sp.Matrix([-l * sp.sin(gamma), l * sp.cos(gamma)])   # the toe is the origin
body = hip + L / 2 * sp.Matrix([sp.cos(phi), sp.sin(phi)])
# Side k = +-1 of the leg: the upper link points along hip -> toe turned by k a, the lower
# link along toe -> hip turned by -k b (the knee is on the same side seen from both ends).
upper = [hip + L1 / 2 * sp.Matrix([sp.sin(gamma + k * a), -sp.cos(gamma + k * a)]) for k in (1, -1)]
lower = [L2 / 2 * sp.Matrix([-sp.sin(gamma - k * b), sp.cos(gamma - k * b)]) for k in (1, -1)]
w_upper = [dot(gamma) + k * time_derivative(a, coordinates) for k in (1, -1)]
w_lower = [dot(gamma) - k * time_derivative(b, coordinates) for k in (1, -1)]


def speed2(p):
    return sum(time_derivative(c, coordinates) ** 2 for c in p)


T_links = LEGS * sum(m_u / 2 * (speed2(pu) + L1**2 / 12 * wu**2) + m_l / 2 * (speed2(pl) + L2**2 / 12 * wl**2)
                     for pu, pl, wu, wl in zip(upper, lower, w_upper, w_lower))
U_links = LEGS * g * sum(m_u * pu[1] + m_l * pl[1] for pu, pl in zip(upper, lower))
kinetic = m / 2 * speed2(body) + I_b / 2 * dot(phi) ** 2 + T_links
potential = m * g * body[1] + U_links
total = m + LEGS * 2 * (m_u + m_l)
com = tuple((m * body[i] + LEGS * sum(m_u * pu[i] + m_l * pl[i] for pu, pl in zip(upper, lower))) / total
            for i in (0, 1))

_upright = {l: delta, gamma: 0, phi: sp.pi / 2}
# Upright stance: dU/dl = F (Q_l = F); by symmetry dU/dgamma = dU/dphi = 0, so tau = 0.
F_eq = sp.simplify(explicit(sp.diff(potential, l), definitions).subs(_upright))

MODEL = Model(
    name="minitaur_legs",
    description="Minitaur bipedal stance with the mass of the hind legs' 5-bar links",
    coordinates=coordinates,
    coordinate_units=("m", "rad", "rad"),
    parameters=(
        dataclasses.replace(minitaur.MODEL.parameters[0], description="body mass (without the legs' links)"),
        *minitaur.MODEL.parameters[1:],
        Parameter(m_u, "kg", "mass of one upper link (4 in all: 2 per hind leg)"),
        Parameter(m_l, "kg", "mass of one lower link (4 in all)"),
    ),
    inputs=minitaur.MODEL.inputs,
    input_units=minitaur.MODEL.input_units,
    kinetic=kinetic,
    potential=potential,
    power=minitaur.MODEL.power,  # the virtual leg's power is the motors' whatever the links weigh
    equilibrium=((l, delta), (gamma, sp.Integer(0)), (phi, sp.pi / 2), (F, F_eq), (tau, sp.Integer(0))),
    com=com,
    total_mass=total,
    gravity=g,
    definitions=definitions,
    extras=minitaur.MODEL.extras,
)
