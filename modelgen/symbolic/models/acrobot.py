"""General two-link acrobot (Spong; Drake's conventions).

theta1 is measured from the downward vertical, theta2 relative to link 1; the
single input torque acts at joint 2. Joint damping b1, b2 is viscous.
"""
import sympy as sp

from modelgen.symbolic.model import Model, Parameter, dot, time_derivative

theta1, theta2 = sp.symbols("theta1 theta2", real=True)
m1, m2, l1, l2, lc1, lc2, I1, I2, b1, b2, g = sp.symbols(
    "m1 m2 l1 l2 lc1 lc2 I1 I2 b1 b2 g", nonnegative=True)
tau = sp.Symbol("tau", real=True)

coordinates = (theta1, theta2)
# Link COM positions; y up, pivot at the origin.
p1 = sp.Matrix([lc1 * sp.sin(theta1), -lc1 * sp.cos(theta1)])
p2 = sp.Matrix([l1 * sp.sin(theta1) + lc2 * sp.sin(theta1 + theta2),
                -l1 * sp.cos(theta1) - lc2 * sp.cos(theta1 + theta2)])
v1 = p1.applyfunc(lambda e: time_derivative(e, coordinates))
v2 = p2.applyfunc(lambda e: time_derivative(e, coordinates))

MODEL = Model(
    name="acrobot",
    description="Two-link acrobot, torque at the elbow (Spong 1995)",
    coordinates=coordinates,
    coordinate_units=("rad", "rad"),
    parameters=(
        Parameter(m1, "kg", "mass of link 1"),
        Parameter(m2, "kg", "mass of link 2"),
        Parameter(l1, "m", "length of link 1"),
        Parameter(l2, "m", "length of link 2"),
        Parameter(lc1, "m", "pivot to COM of link 1"),
        Parameter(lc2, "m", "joint 2 to COM of link 2"),
        Parameter(I1, "kg m^2", "inertia of link 1 about its COM"),
        Parameter(I2, "kg m^2", "inertia of link 2 about its COM"),
        Parameter(b1, "N m s", "viscous damping at joint 1"),
        Parameter(b2, "N m s", "viscous damping at joint 2"),
        Parameter(g, "m/s^2", "gravitational acceleration"),
    ),
    inputs=(tau,),
    input_units=("N m",),
    kinetic=(m1 / 2 * v1.dot(v1) + m2 / 2 * v2.dot(v2)
             + I1 / 2 * dot(theta1) ** 2 + I2 / 2 * (dot(theta1) + dot(theta2)) ** 2),
    potential=g * (m1 * p1[1] + m2 * p2[1]),
    power=tau * dot(theta2),
    dissipation=(b1 * dot(theta1) ** 2 + b2 * dot(theta2) ** 2) / 2,
    equilibrium=((theta1, sp.pi), (theta2, sp.Integer(0)), (tau, sp.Integer(0))),
    gravity=g,
)
