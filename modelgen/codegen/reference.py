"""The controller step of the generated header, in numpy double precision.

The same contract as ``<prefix>_controller_step`` (templates/c_header.h.j2): plausibility
gate, hold, safe output, rate estimator, LQR, motor map, clamps, slew limit. It supplies the
header's self-test vectors at build time and the host reference of the firmware tests.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STATUS = {"OK": 0x00, "SATURATED": 0x01, "SLEW_LIMITED": 0x02, "INPUT_NONFINITE": 0x04, "OUT_OF_REACH": 0x08,
          "GLITCH_REJECTED": 0x10, "ESTIMATOR_RESET": 0x20, "SAFE_OUTPUT": 0x40, "NUMERIC_FAULT": 0x80}
S = type("S", (), STATUS)  # S.SATURATED etc.


@dataclass(frozen=True)
class StepDesign:
    """What the header bakes into its controller step."""
    K: np.ndarray
    x_eq: np.ndarray
    u_eq: np.ndarray
    u_min: np.ndarray
    u_max: np.ndarray
    u_safe: np.ndarray          # lqr_control's output for a non-finite state
    alpha: float                # estimator gain dt / (tau + dt)
    rate: float                 # 1 / dt
    leg: object                 # FiveBarLeg with numbers, or None
    legs: int
    motor_limit: float          # per motor (inf: none)
    max_step: np.ndarray | None
    hold_ticks: int
    safe_output: np.ndarray
    slew_step: np.ndarray | None

    @property
    def n(self) -> int:
        return len(self.x_eq) // 2

    @classmethod
    def from_config(cls, model, config, gains, x_eq, u_eq) -> "StepDesign":
        from modelgen.config import Safety
        from modelgen.kinematics import FiveBarLeg

        nu = len(model.inputs)
        is_leg = bool(model.extras.get("leg"))
        safety = config.safety or Safety(None, 0, np.zeros(2 if is_leg else nu), None)
        leg = FiveBarLeg(*(config.parameters[k] for k in model.extras["leg"])) if is_leg else None
        dt = config.dt
        return cls(np.asarray(gains, float), np.asarray(x_eq, float), np.asarray(u_eq, float),
                   np.asarray(config.u_min, float), np.asarray(config.u_max, float),
                   np.zeros(nu) if is_leg else np.asarray(safety.safe_output, float),
                   dt / (config.velocity_filter_tau + dt), 1.0 / dt, leg, config.legs or 1,
                   config.motor_torque_limit or np.inf,
                   None if safety.max_rate is None else np.asarray(safety.max_rate) * dt, safety.hold_ticks,
                   np.asarray(safety.safe_output, float),
                   None if safety.slew_rate is None else np.asarray(safety.slew_rate) * dt)


def lqr_control(d: StepDesign, x) -> tuple[np.ndarray, int]:
    x = np.asarray(x, float)
    if not np.all(np.isfinite(x)):
        return d.u_safe.copy(), S.INPUT_NONFINITE
    with np.errstate(over="ignore", invalid="ignore"):
        acc = d.u_eq - d.K @ (x - d.x_eq)
    if np.any(np.isnan(acc)):
        return d.u_safe.copy(), S.NUMERIC_FAULT
    u = np.clip(acc, d.u_min, d.u_max)
    return u, S.SATURATED if np.any(u != acc) else S.OK


def motor_map(d: StepDesign, l: float) -> np.ndarray:
    """The 2x2 matrix taking (F, tau) to per-leg motor torques (tau1, tau2) at leg length l."""
    cols = [np.ravel(d.leg.motor_torques_numeric(F, tau, l, legs=d.legs)) for F, tau in ((1.0, 0.0), (0.0, 1.0))]
    return np.array(cols).T


class ControllerStep:
    """One instance per estimator: ``step(measurement) -> (command, status)``."""

    def __init__(self, design: StepDesign):
        self.d = design
        self.reset()

    def reset(self):
        n, n_out = self.d.n, len(self.d.safe_output)
        self.m_prev, self.q_prev, self.v = np.zeros(n), np.zeros(n), np.zeros(n)
        self.out_prev = np.zeros(n_out)
        self.started, self.held = False, 0

    def _safe(self, status):
        self.reset()
        self.last_x = None
        return self.d.safe_output.copy(), status | S.SAFE_OUTPUT

    def coordinates(self, m) -> np.ndarray | None:
        """Coordinates from a measurement, or None outside the leg's reach."""
        if self.d.leg is None:
            return np.array(m, float)
        half = (m[1] - m[0]) / 2
        if not 0 < half < np.pi:
            return None
        l, g = (float(v) for v in self.d.leg.forward_numeric(m[0], m[1], m[2]))
        return np.array([l, g, *m[2:]])

    def step(self, measurement) -> tuple[np.ndarray, int]:
        d, m = self.d, np.asarray(measurement, float)
        self.last_x = None
        n, status, ok = d.n, S.OK, True
        q = None
        if not np.all(np.isfinite(m)):
            ok, status = False, status | S.INPUT_NONFINITE
        else:
            q = self.coordinates(m)
            if q is None:
                ok, status = False, status | S.OUT_OF_REACH
        if ok and self.started and d.max_step is not None:
            if np.any(~(np.abs(m - self.m_prev) <= d.max_step * (self.held + 1))):
                ok, status = False, status | S.GLITCH_REJECTED
        if not ok:
            if not self.started or self.held >= d.hold_ticks:
                return self._safe(status)
            self.held += 1
            x = np.concatenate([self.q_prev, self.v])
        else:
            if not self.started:
                self.q_prev, self.v = q.copy(), np.zeros(n)
                self.out_prev = d.safe_output.copy()
                self.started, self.held = True, 0
                status |= S.ESTIMATOR_RESET
            rate = d.rate / (self.held + 1)
            with np.errstate(over="ignore", invalid="ignore"):
                self.v = self.v + d.alpha * ((q - self.q_prev) * rate - self.v)
            self.q_prev, self.m_prev, self.held = q.copy(), m.copy(), 0
            x = np.concatenate([q, self.v])
            if not np.all(np.isfinite(self.v)):
                return self._safe(status | S.NUMERIC_FAULT)
        self.last_x = x
        u, st = lqr_control(d, x)
        status |= st
        if status & S.NUMERIC_FAULT:
            return self._safe(status)
        if d.leg is not None:
            out = motor_map(d, x[0]) @ u
            clipped = np.clip(out, -d.motor_limit, d.motor_limit)
            if np.any(clipped != out):
                status |= S.SATURATED
            out = clipped
        else:
            out = u
        if d.slew_step is not None:
            limited = np.clip(out, self.out_prev - d.slew_step, self.out_prev + d.slew_step)
            if np.any(limited != out):
                status |= S.SLEW_LIMITED
            out = limited
        if not np.all(np.isfinite(out)):
            return self._safe(status | S.NUMERIC_FAULT)
        self.out_prev = out.copy()
        return out, status


def output_scale(d: StepDesign, x) -> float:
    """Size of the summed terms behind a command at state x: the floating-point error of the
    dot product u_eq - K (x - x_eq) is relative to it (then mapped to the motors)."""
    if x is None:
        return 0.0
    s_u = np.abs(d.u_eq) + np.abs(d.K) @ (np.abs(x) + np.abs(d.x_eq))
    if d.leg is not None:
        s_u = np.abs(motor_map(d, x[0])) @ s_u
    return float(np.max(s_u))
