"""Gain scheduling over one parameter (issue 12, section 2): the robot standing at other heights.

The config's [schedule] names a parameter (Minitaur: the equilibrium leg length delta) and a grid
of its values. At each value the equilibrium is linearized and the LQR designed with the same Q
and R; the header holds the table and interpolates gains, equilibrium state and holding input
linearly between the two grid values around the requested one (<prefix>_schedule_at). A
schedule is only as good as its interpolation, so the sampled closed loop x+ = (Ad - Bd K) x is
checked with the true linearization at every grid value and at ``checks_between`` evenly spaced
values inside each interval, with the interpolated gains; a spectral radius >= 1 anywhere refuses
the build.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from modelgen.config import FLOAT_SAFE
from modelgen.design.gains import header_gains, linear_design
from modelgen.design.loop import check_loop, estimator_dynamics
from modelgen.errors import InputError, UnstableLoopError


@dataclass(frozen=True)
class GainSchedule:
    parameter: str
    values: np.ndarray     # (N,) strictly increasing
    K: np.ndarray          # (N, nu, nx): the gains the header uses at each value
    x_eq: np.ndarray       # (N, nx)
    u_eq: np.ndarray       # (N, nu)
    checks: tuple          # ((value, spectral radius of the emitted loop, at a grid value), ...)
    max_rate: float = 0.0  # the setpoint's ramp rate (units/s): the config's, or SETPOINT_LAG's rule

    def at(self, value: float):
        """(K, x_eq, u_eq) interpolated as the header does, or None outside the table."""
        v = self.values
        if not (np.isfinite(value) and v[0] <= value <= v[-1]):
            return None
        i = min(int(np.searchsorted(v, value, side="right")) - 1, len(v) - 2)
        t = (value - v[i]) / (v[i + 1] - v[i])
        lerp = lambda a: a[i] + t * (a[i + 1] - a[i])
        return lerp(self.K), lerp(self.x_eq), lerp(self.u_eq)

    @property
    def worst(self) -> tuple:
        return max(self.checks, key=lambda c: c[1])


# The default ramp rate of the setpoint: a ramp at rate r is followed with a lag of about
# r / |sigma| (sigma the slowest closed-loop eigenvalue's real part over the table); the default
# keeps that lag at this fraction of the table's span.
SETPOINT_LAG = 0.05


def at_value(config, value: float):
    """``config`` with the scheduled parameter set to ``value``."""
    name = config.schedule.parameter
    return dataclasses.replace(config, parameters={**config.parameters, name: float(value)})


def _design_at(model, config, value):
    try:
        return linear_design(model, at_value(config, value))
    except InputError as exc:
        raise InputError(f"{exc} (schedule: at {config.schedule.parameter} = {value:.6g})") from None


def design_schedule(model, config) -> GainSchedule:
    """The LQR design at each grid value and the stability check at and between them."""
    sch = config.schedule
    values = np.array(sch.values, float)
    Ks, xs, us, at_grid = [], [], [], {}
    for v in values:
        d, x_eq, u_eq = at_grid[float(v)] = _design_at(model, config, v)
        Ks.append(header_gains(model, config, d))
        xs.append(np.asarray(x_eq, float))
        us.append(np.asarray(u_eq, float))
    slowest = min(float(np.min(np.abs(np.real(at_grid[float(v)][0].eig)))) for v in values)
    max_rate = sch.max_rate if sch.max_rate is not None else SETPOINT_LAG * slowest * float(values[-1] - values[0])
    table = GainSchedule(sch.parameter, values, np.array(Ks), np.array(xs), np.array(us), (), float(max_rate))
    if config.scalar == "float":
        big = max(np.abs(values).max(), np.abs(table.K).max(), np.abs(table.x_eq).max(), np.abs(table.u_eq).max())
        if big > FLOAT_SAFE:
            raise InputError(f"{config.source}: the gain schedule holds {big:g}, which does not fit the float header "
                             f"(|value| <= {FLOAT_SAFE:g})")
    points = []
    for i in range(len(values) - 1):
        points.append((values[i], True))
        for k in range(1, sch.checks_between + 1):
            points.append((values[i] + k / (sch.checks_between + 1) * (values[i + 1] - values[i]), False))
    points.append((values[-1], True))
    checks = []
    for v, grid in points:
        # the true linearization there (between grid values its LQR is unused), closed through
        # the header's estimator with the interpolated law
        d = at_grid[float(v)][0] if grid else _design_at(model, config, v)[0]
        K, x_eq, u_eq = table.at(v)
        rho = check_loop(estimator_dynamics(model, at_value(config, v), K, x_eq, u_eq), d.Ad, d.Bd).spectral_radius
        checks.append((float(v), rho, grid))
    out = dataclasses.replace(table, checks=tuple(checks))
    v, rho, grid = out.worst
    if not rho < 1 and not config.allow_unstable:
        raise UnstableLoopError(f"{config.source}: the gain schedule over {sch.parameter} is unstable "
                         f"{'at' if grid else 'between grid values, at'} {sch.parameter} = {v:.6g} "
                         f"(sampled closed loop with the {config.estimator.kind} estimator: spectral radius "
                         f"{rho:.6f}): refine schedule.values")
    return out
