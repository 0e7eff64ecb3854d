"""Reaction-wheel pendulum: a user model file for `modelgen build --model examples/reaction_wheel.py`.

A pendulum pivoted at the ground (angle theta from the upright, rad) carries a wheel at
distance l_w from the pivot; a motor between pendulum and wheel turns the wheel (angle psi
relative to the pendulum) with torque tau. The wheel's reaction torque balances the pendulum;
psi itself has no potential (any psi is an equilibrium), its rate is what the motor spends.
"""
import sympy as sp

from modelgen.symbolic.model import Model, Parameter, dot

theta, psi = sp.symbols("theta psi", real=True)
m_p, l_p, I_p, m_w, l_w, I_w, g = sp.symbols("m_p l_p I_p m_w l_w I_w g", positive=True)
tau = sp.Symbol("tau", real=True)

MODEL = Model(
    name="reaction_wheel",
    description="Reaction-wheel inverted pendulum (motor torque between pendulum and wheel)",
    coordinates=(theta, psi),
    coordinate_units=("rad", "rad"),
    parameters=(
        Parameter(m_p, "kg", "pendulum mass"),
        Parameter(l_p, "m", "pivot to pendulum COM"),
        Parameter(I_p, "kg m^2", "pendulum inertia about its COM"),
        Parameter(m_w, "kg", "wheel mass"),
        Parameter(l_w, "m", "pivot to wheel axle"),
        Parameter(I_w, "kg m^2", "wheel inertia about its axle"),
        Parameter(g, "m/s^2", "gravitational acceleration"),
    ),
    inputs=(tau,),
    input_units=("N m",),
    # the wheel's absolute angle is theta + psi
    kinetic=(I_p + m_p * l_p**2 + m_w * l_w**2) / 2 * dot(theta) ** 2 + I_w / 2 * (dot(theta) + dot(psi)) ** 2,
    potential=(m_p * l_p + m_w * l_w) * g * sp.cos(theta),
    power=tau * dot(psi),
    equilibrium=((theta, sp.Integer(0)), (psi, sp.Integer(0)), (tau, sp.Integer(0))),
)
