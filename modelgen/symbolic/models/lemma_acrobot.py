"""The paper's acrobot of Lemma 2.1 (eq. 22-26).

First link massless with length r (the locked leg), second link identical to the
Minitaur body; coordinates (gamma, phi) as in the Minitaur model, input tau.
"""
import sympy as sp

from modelgen.symbolic.model import Model, Parameter, dot, time_derivative

gamma, phi = sp.symbols("gamma phi", real=True)
m, I_b, L, g, r = sp.symbols("m I_b L g r", positive=True)
tau = sp.Symbol("tau", real=True)

coordinates = (gamma, phi)
# Paper eq. 22-23.
x = -r * sp.sin(gamma) + L / 2 * sp.cos(phi)
y = r * sp.cos(gamma) + L / 2 * sp.sin(phi)

MODEL = Model(
    name="lemma_acrobot",
    description="Acrobot of Lemma 2.1: massless first link r, body as second link",
    coordinates=coordinates,
    coordinate_units=("rad", "rad"),
    parameters=(
        Parameter(m, "kg", "body mass"),
        Parameter(I_b, "kg m^2", "body pitch inertia about its COM"),
        Parameter(L, "m", "body length"),
        Parameter(g, "m/s^2", "gravitational acceleration"),
        Parameter(r, "m", "length of the massless first link (locked leg length)"),
    ),
    inputs=(tau,),
    input_units=("N m",),
    kinetic=m / 2 * (time_derivative(x, coordinates) ** 2 + time_derivative(y, coordinates) ** 2)
    + I_b / 2 * dot(phi) ** 2,
    potential=m * g * y,
    power=tau * (dot(gamma) - dot(phi)),  # eq. 26
    equilibrium=((gamma, sp.Integer(0)), (phi, sp.pi / 2), (tau, sp.Integer(0))),
    com=(x, y),
    total_mass=m,
    gravity=g,
)
