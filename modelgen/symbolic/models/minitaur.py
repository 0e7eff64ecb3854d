"""Minitaur in bipedal stance: the extensible double inverted pendulum (paper eq. 7-12).

The two hind legs act in parallel as one massless, extensible virtual leg pinned
at the toe; the body is a rigid link (mass m, pitch inertia I_b, length L, COM
at its middle). q = (l, gamma, phi); inputs F (along the leg) and tau (hip).
"""
import sympy as sp

from modelgen.symbolic.model import Model, Parameter, dot, time_derivative

l, gamma, phi = sp.symbols("l gamma phi", real=True)
m, I_b, L, g = sp.symbols("m I_b L g", positive=True)
L1, L2, delta = sp.symbols("L1 L2 delta", positive=True)
F, tau = sp.symbols("F tau", real=True)

coordinates = (l, gamma, phi)
# Body COM, paper eq. 9-10.
x_cm = -l * sp.sin(gamma) + L / 2 * sp.cos(phi)
y_cm = l * sp.cos(gamma) + L / 2 * sp.sin(phi)
x_cm_dot = time_derivative(x_cm, coordinates)
y_cm_dot = time_derivative(y_cm, coordinates)

MODEL = Model(
    name="minitaur",
    description="Minitaur bipedal stance: extensible double inverted pendulum (Topping et al. 2016)",
    coordinates=coordinates,
    coordinate_units=("m", "rad", "rad"),
    parameters=(
        Parameter(m, "kg", "body mass (legs neglected)"),
        Parameter(I_b, "kg m^2", "body pitch inertia about its COM"),
        Parameter(L, "m", "hip-to-hip body length"),
        Parameter(g, "m/s^2", "gravitational acceleration"),
        Parameter(L1, "m", "upper leg link (5-bar)"),
        Parameter(L2, "m", "lower leg link (5-bar)"),
        Parameter(delta, "m", "equilibrium leg length"),
    ),
    inputs=(F, tau),
    input_units=("N", "N m"),
    # Paper eq. 7-8.
    kinetic=m / 2 * (x_cm_dot**2 + y_cm_dot**2) + I_b / 2 * dot(phi) ** 2,
    potential=m * g * y_cm,
    # Paper eq. 12: tau acts on beta = gamma - phi, F on l.
    power=tau * (dot(gamma) - dot(phi)) + F * dot(l),
    # Upright stance, paper section 2.3.
    equilibrium=((l, delta), (gamma, sp.Integer(0)), (phi, sp.pi / 2), (F, m * g), (tau, sp.Integer(0))),
    com=(x_cm, y_cm),
    total_mass=m,
    gravity=g,
    extras={"leg": ("L1", "L2"), "leg_length": "l", "leg_angle": "gamma", "pitch": "phi",
            # the sagittal plane reflected about the vertical through the toe (proven by symbolic.symmetry)
            "mirror": {gamma: -gamma, phi: sp.pi - phi, tau: -tau}},
)
