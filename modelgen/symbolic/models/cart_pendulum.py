"""The N-link inverted pendulum on a cart: a built-in family for scale, `cart_pendulum_N`.

A cart (mass M_c, position x) carries a chain of N rigid massless links of length l with a
point mass m at each joint's far end; link angles theta_1..theta_N are absolute, from the
upright. Input: the horizontal force F on the cart. Upright: all theta = 0, F = 0.
"""
from __future__ import annotations

from functools import lru_cache

import sympy as sp

from modelgen.symbolic.model import Model, Parameter, dot, time_derivative

MAX_LINKS = 20


@lru_cache(maxsize=None)
def model(n: int) -> Model:
    if not (isinstance(n, int) and 1 <= n <= MAX_LINKS):
        raise ValueError(f"cart_pendulum: 1 <= N <= {MAX_LINKS} links, got {n!r}")
    x = sp.Symbol("x", real=True)
    theta = sp.symbols(f"theta1:{n + 1}", real=True)
    M_c, m, l, g = sp.symbols("M_c m l g", positive=True)
    F = sp.Symbol("F", real=True)
    q = (x, *theta)
    px, py, kinetic, potential = x, sp.Integer(0), M_c / 2 * dot(x) ** 2, sp.Integer(0)
    for th in theta:
        px, py = px + l * sp.sin(th), py + l * sp.cos(th)
        kinetic += m / 2 * (time_derivative(px, q) ** 2 + time_derivative(py, q) ** 2)
        potential += m * g * py
    return Model(
        name=f"cart_pendulum_{n}",
        description=f"{n}-link inverted pendulum on a cart (point masses)",
        coordinates=q,
        coordinate_units=("m",) + ("rad",) * n,
        parameters=(Parameter(M_c, "kg", "cart mass"), Parameter(m, "kg", "mass at the end of each link"),
                    Parameter(l, "m", "length of each link"), Parameter(g, "m/s^2", "gravitational acceleration")),
        inputs=(F,),
        input_units=("N",),
        kinetic=kinetic,
        potential=potential,
        power=F * dot(x),
        equilibrium=tuple((c, sp.Integer(0)) for c in q) + ((F, sp.Integer(0)),),
    )


def config_text(n: int) -> str:
    """A config for `cart_pendulum_N`: 1 kg cart, 0.1 kg and 0.2 m per link, Bryson weights."""
    x_max = ", ".join(["0.5"] + ["0.1"] * n + ["1.0"] + ["1.0"] * n)
    return f"""# Built-in config of cart_pendulum_{n} (generated): 1 kg cart, links of 0.2 m with 0.1 kg each.
model = "cart_pendulum_{n}"

[parameters]
M_c = 1.0
m = 0.1
l = 0.2
g = 9.81

[lqr]
x_max = [{x_max}]
u_max = [20.0]
gains = "discrete"

[firmware]
rate_hz = 1000.0
scalar = "float"
prefix = "cart_pendulum_{n}"
u_min = [-100.0]
u_max = [100.0]

[simulation]
fall_q = {{x = 2.0}}
x0 = {{theta1 = "1 deg"}}
"""
