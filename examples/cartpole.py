"""Cart-pole: a user model file for `modelgen build --model examples/cartpole.py`.

Cart position x (m), pendulum angle theta (rad) from the upright, positive
towards +x; cart friction b (viscous), pendulum inertia I about its COM, COM at
distance l from the pivot. Input: horizontal force F on the cart.
"""
import sympy as sp

from modelgen.symbolic.model import Model, Parameter, dot, time_derivative

x, theta = sp.symbols("x theta", real=True)
M, m, b, I, l, g = sp.symbols("M m b I l g", positive=True)
F = sp.Symbol("F", real=True)

coordinates = (x, theta)
px = x + l * sp.sin(theta)  # pendulum COM
py = l * sp.cos(theta)

MODEL = Model(
    name="cartpole",
    description="Cart-pole with cart friction (inverted pendulum on a cart)",
    coordinates=coordinates,
    coordinate_units=("m", "rad"),
    parameters=(
        Parameter(M, "kg", "cart mass"),
        Parameter(m, "kg", "pendulum mass"),
        Parameter(b, "N s/m", "cart viscous friction"),
        Parameter(I, "kg m^2", "pendulum inertia about its COM"),
        Parameter(l, "m", "pivot to pendulum COM"),
        Parameter(g, "m/s^2", "gravitational acceleration"),
    ),
    inputs=(F,),
    input_units=("N",),
    kinetic=M / 2 * dot(x) ** 2
    + m / 2 * (time_derivative(px, coordinates) ** 2 + time_derivative(py, coordinates) ** 2)
    + I / 2 * dot(theta) ** 2,
    potential=m * g * py,
    power=F * dot(x),
    dissipation=b * dot(x) ** 2 / 2,
    equilibrium=((x, sp.Integer(0)), (theta, sp.Integer(0)), (F, sp.Integer(0))),
    gravity=g,
)
