"""The controller step of the generated header, in numpy double precision.

The same contract as ``<prefix>_controller_step`` (templates/c_header.h.j2): plausibility
gate, hold, safe output, state estimator ([estimator] kind: rates by filtered differences, the
pitch rate from the gyro with a complementary pitch filter, or the steady-state Kalman filter),
LQR, motor map, clamps, slew limit. It supplies the header's self-test vectors at build time and
the host reference of the firmware tests.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from modelgen.design.contact import admissible_rows, ground_force_in_torques, project
from modelgen.design.estimator import transient_gain  # noqa: F401 (the header's gain after a seed; re-exported)
from modelgen.design.library_table import IMU_ROW, REST_TICKS_MAX, keep_level
from modelgen.symbolic.numerics import casadi_model

STATUS = {"OK": 0x00, "SATURATED": 0x01, "SLEW_LIMITED": 0x02, "INPUT_NONFINITE": 0x04, "OUT_OF_REACH": 0x08,
          "GLITCH_REJECTED": 0x10, "ESTIMATOR_RESET": 0x20, "SAFE_OUTPUT": 0x40, "NUMERIC_FAULT": 0x80,
          "IMPLAUSIBLE": 0x100, "CONTACT_LIMITED": 0x200, "CONTACT_LOST": 0x400,
          "LIBRARY_TRACKING": 0x800, "LIBRARY_NONE": 0x1000}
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
    estimator: str = "differences"   # config.Estimator.kind
    pitch_b: float = 0.0             # gyro: complementary filter weight tau / (tau + dt)
    gyro_max: float | None = None    # gyro, kalman: |gyro| beyond this (phi's max_rate) is rejected
    kf: object = None                # kalman: design.estimator.KalmanDesign (rounded as in the header)
    schedule: object = None          # design.schedule.GainSchedule, or None
    nominal: float = 0.0             # the scheduled parameter's config value (the default setpoint)
    window: tuple | None = None      # (lo, hi) per measured input: the plausibility window, or None
    contact: object = None           # design.contact.ContactLimits: the step keeps the toe's contact
    ground_force: object = None      # with contact: (x, motor map) -> (G, g0), GRF = G tau + g0
    gate_noise: np.ndarray | None = None   # per measured input, added to max_step * ticks (design.window)
    library: object = None           # design.library_table.LibraryTable: tracked outside the LQR's set
    forward: object = None           # kalman, predict "nonlinear": (x, u) -> x' of the model, the predictor's RK4
    library_seed: object = None      # design.library_table.SeedWait: no entry selected before its wait after a seed
    lqr_keep: float = 0.0            # design.library_table.keep_level: the LQR's band once it acted inside its funnel

    @property
    def n(self) -> int:
        return len(self.x_eq) // 2

    @property
    def gyro(self) -> bool:
        """The step takes the gyro's pitch rate as a last measurement."""
        return self.estimator != "differences"

    @classmethod
    def from_design(cls, design) -> "StepDesign":
        """What ``design`` (design.controller.ControllerDesign) bakes into the step."""
        model, config, safety, dyn = design.model, design.config, design.safety, design.estimator
        nu = len(model.inputs)
        is_leg = bool(model.extras.get("leg"))
        dt = config.dt
        est = config.estimator
        extra = dict(window=design.window, gate_noise=design.gate_noise, library=design.library,
                     library_seed=design.library_seed)
        if design.library is not None:
            extra.update(lqr_keep=keep_level(design.library, config.library.lqr_keep))
        if est.kind == "kalman" and est.predict == "nonlinear":
            cm = casadi_model(model)
            p = [float(config.parameters[k]) for k in cm.parameter_names]
            extra.update(forward=lambda x, u: np.array(cm.forward_dynamics(x, u, p), dtype=float).ravel())
        if config.schedule is not None:
            extra.update(schedule=design.schedule, nominal=float(config.parameters[config.schedule.parameter]))
        if design.contact is not None:
            values = dict(config.parameters)
            extra.update(contact=design.contact,
                         ground_force=lambda x, M: ground_force_in_torques(model, values, x, M))
        return cls(np.asarray(design.gains, float), design.x_eq, design.u_eq,
                   np.asarray(config.u_min, float), np.asarray(config.u_max, float),
                   np.zeros(nu) if is_leg else np.asarray(safety.safe_output, float),
                   dyn.alpha, dyn.rate, dyn.leg, config.legs or 1,
                   config.motor_torque_limit or np.inf,
                   None if safety.max_rate is None else np.asarray(safety.max_rate) * dt, safety.hold_ticks,
                   np.asarray(safety.safe_output, float),
                   None if safety.slew_rate is None else np.asarray(safety.slew_rate) * dt,
                   estimator=est.kind, kf=design.kalman, pitch_b=dyn.pitch_b,
                   gyro_max=None if safety.max_rate is None or est.kind == "differences"
                   else float(safety.max_rate[2]), **extra)


def lqr_control(d: StepDesign, x, value: float | None = None) -> tuple[np.ndarray, int]:
    """The header's lqr_control, or with a schedule its lqr_control_at(value)."""
    x = np.asarray(x, float)
    K, x_eq, u_eq = d.K, d.x_eq, d.u_eq
    if value is not None:
        law = d.schedule.at(value)
        if law is None:
            return d.u_safe.copy(), S.INPUT_NONFINITE
        K, x_eq, u_eq = law
    if not np.all(np.isfinite(x)):
        return d.u_safe.copy(), S.INPUT_NONFINITE
    with np.errstate(over="ignore", invalid="ignore"):
        acc = u_eq - K @ (x - x_eq)
    if np.any(np.isnan(acc)):
        return d.u_safe.copy(), S.NUMERIC_FAULT
    u = np.clip(acc, d.u_min, d.u_max)
    return u, S.SATURATED if np.any(u != acc) else S.OK


def motor_map(d: StepDesign, l: float) -> np.ndarray:
    """The 2x2 matrix taking (F, tau) to per-leg motor torques (tau1, tau2) at leg length l."""
    cols = [np.ravel(d.leg.motor_torques_numeric(F, tau, l, legs=d.legs)) for F, tau in ((1.0, 0.0), (0.0, 1.0))]
    return np.array(cols).T


class ControllerStep:
    """One instance per estimator: ``step(measurement) -> (command, status)``. A measurement is
    the header's measured inputs (motor angles, pitch ...), then the gyro's pitch rate when the
    design reads one."""

    def __init__(self, design: StepDesign):
        self.d = design
        self.setpoint = self.target = None  # a schedule's setpoint (None: the config's value); kept by reset
        self.reset()

    def reset(self):
        n, n_out = self.d.n, len(self.d.safe_output)
        self.m_prev, self.q_prev, self.v = np.zeros(n), np.zeros(n), np.zeros(n)
        self.xhat = np.zeros(0 if self.d.kf is None else self.d.kf.Ad.shape[0])
        self.kf_ticks = self.seed_n = 0   # seed_n, seed_ss: the seed's test (design.library_table.SeedWait)
        self.seed_ss = 0.0
        self.rest_q, self.rest_n, self.rest_seeded = np.zeros(n), 0, False   # the rest seed (rest)
        self.rest_b = 0.0   # the mean gyro reading at rest: the gyro's bias (the robot still)
        self.gyro_prev = 0.0
        self.out_prev = np.zeros(n_out)
        self.started, self.held = False, 0
        self.lib_code, self.lib_tick = 0, 0
        self.lqr_inside = False   # the LQR has acted with the estimate in its funnel (the band, lqr_keep)

    def set_setpoint(self, value) -> int:
        """The header's set_<parameter>: 0, or -1 (unchanged) outside the schedule; the setpoint
        then ramps to it (ramp_setpoint)."""
        v = self.d.schedule.values
        if not (value >= v[0] and value <= v[-1]):
            return -1
        if self.setpoint is None:
            self.setpoint = self.d.nominal
        self.target = float(value)
        return 0

    def ramp_setpoint(self) -> float:
        """The header's setpoint_ramp: the setpoint moved towards the target by at most one step."""
        if self.setpoint is None:
            return self.d.nominal
        step = self.d.schedule.max_rate / self.d.rate
        if self.target > self.setpoint + step:
            self.setpoint = self.setpoint + step
        elif self.target < self.setpoint - step:
            self.setpoint = self.setpoint - step
        else:
            self.setpoint = self.target
        return self.setpoint

    def _safe(self, status):
        self.reset()  # a schedule's setpoint survives it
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
        return np.array([l, g, *m[2:self.d.n]])

    def _state(self) -> np.ndarray:
        """The state the LQR sees, from the estimator's memory."""
        d, n = self.d, self.d.n
        if d.estimator == "kalman":
            return d.x_eq + self.xhat[: 2 * n]
        return np.concatenate([self.q_prev, self.v])  # gyro: q_prev = (l, gamma_est, phi_est)

    def _accept(self, m, q):
        """Update the estimator with an accepted sample; returns the status bits it adds."""
        d, n = self.d, self.d.n
        status = S.OK
        k = self.held + 1
        seed = not self.started
        if seed:
            self.out_prev = d.safe_output.copy()
            self.started, status = True, S.ESTIMATOR_RESET
        with np.errstate(over="ignore", invalid="ignore"):
            if d.estimator == "kalman":
                kf = d.kf
                if seed:  # measured positions (or their mean at rest), zero rates, zero bias
                    self.xhat = np.zeros(kf.Ad.shape[0])
                    self.xhat[:n] = q - d.x_eq[:n]
                    self.kf_ticks = self.seed_n = 0
                    self.seed_ss = 0.0
                    self.rest_seeded = self.rest_n >= self.rest_ticks > 0
                    if self.rest_seeded:   # the rest's readings count as the transient's corrections
                        self.xhat[:n] = self.rest_q - d.x_eq[:n]
                        if d.gyro:
                            self.xhat[-1] = self.rest_b
                        self.kf_ticks = min(self.rest_n, int(kf.L_ticks[-1]))
                    self.rest_n = 0
                else:
                    y = np.array([q[0] - d.x_eq[0], (q[1] - m[2]) - (d.x_eq[1] - d.x_eq[2]), m[2] - d.x_eq[2],
                                  m[3] - d.x_eq[n + 2]])
                    nu = y - kf.C @ self.xhat
                    if d.library_seed is not None and self.seed_n < d.library_seed.ticks:   # the seed's test
                        self.seed_ss += float(nu[IMU_ROW]) ** 2
                        self.seed_n += 1
                    self.xhat = self.xhat + transient_gain(kf, self.kf_ticks) @ nu
                ok = np.all(np.isfinite(self.xhat))
            elif d.estimator == "gyro":
                beta, gyro = q[1] - m[2], m[3]
                if seed:
                    self.q_prev, self.v = np.array([q[0], q[1], m[2]]), np.zeros(n)
                else:
                    phi = (d.pitch_b * (self.q_prev[2] + (gyro + self.gyro_prev) * k * (0.5 / d.rate))
                           + (1 - d.pitch_b) * m[2])
                    qe = np.array([q[0], beta + phi, phi])
                    self.v = self.v + d.alpha * ((qe - self.q_prev) * (d.rate / k) - self.v)
                    self.q_prev = qe
                self.gyro_prev = gyro
                ok = np.all(np.isfinite(self.v)) and np.all(np.isfinite(self.q_prev))
            else:
                if seed:
                    self.q_prev, self.v = q.copy(), np.zeros(n)
                self.v = self.v + d.alpha * ((q - self.q_prev) * (d.rate / k) - self.v)
                self.q_prev = q.copy()
                ok = np.all(np.isfinite(self.v))
        self.m_prev, self.held = m[:n].copy(), 0
        return status if ok else status | S.NUMERIC_FAULT

    def _read(self, m) -> tuple[np.ndarray | None, int]:
        """The coordinates of a measurement and the status bits of its rejection (non-finite,
        outside the plausibility window, out of the leg's reach): (None, bits) if rejected."""
        d = self.d
        if not np.all(np.isfinite(m)):
            return None, S.INPUT_NONFINITE
        if d.window is not None and not np.all((m[:d.n] >= d.window[0]) & (m[:d.n] <= d.window[1])):
            return None, S.IMPLAUSIBLE
        q = self.coordinates(m)
        return (q, S.OK) if q is not None else (None, S.OUT_OF_REACH)

    @property
    def rest_ticks(self) -> int:
        seed = self.d.library_seed
        return 0 if seed is None else seed.rest_ticks

    def rest(self, measurement) -> tuple[np.ndarray, int]:
        """The header's estimator_rest: at rest before the release, the running mean of the
        coordinates (exponential beyond REST_TICKS_MAX readings) and the safe output; a rejected
        sample restarts it; an estimator already seeded is reset first."""
        d, m = self.d, np.asarray(measurement, float)
        if self.rest_ticks == 0:
            raise ValueError("this step has no rest seed")
        if self.started:
            self.reset()
        q, status = self._read(m)
        status |= S.SAFE_OUTPUT
        if q is None:
            self.rest_n = 0
        else:
            k = min(self.rest_n + 1, REST_TICKS_MAX)
            self.rest_q = self.rest_q + (q - self.rest_q) / k
            if d.gyro:
                self.rest_b = self.rest_b + (m[3] - self.rest_b) / k
            self.rest_n = k
        return d.safe_output.copy(), status

    def step(self, measurement) -> tuple[np.ndarray, int]:
        d, m = self.d, np.asarray(measurement, float)
        self.last_x = None
        n = d.n
        q, status = self._read(m)
        ok = q is not None
        if ok and self.started and d.max_step is not None:
            allow = d.max_step * (self.held + 1) + (0.0 if d.gate_noise is None else d.gate_noise)
            if np.any(~(np.abs(m[:n] - self.m_prev) <= allow)):
                ok, status = False, status | S.GLITCH_REJECTED
        if ok and d.gyro and d.gyro_max is not None and not abs(m[n]) <= d.gyro_max:
            ok, status = False, status | S.GLITCH_REJECTED
        if not ok:
            if not self.started or self.held >= d.hold_ticks:
                return self._safe(status)
            self.held += 1
        else:
            status |= self._accept(m, q)
            if status & S.NUMERIC_FAULT:
                return self._safe(status)
        x = self._state()
        self.last_x = x
        tracked = None
        if d.library is not None:  # outside the LQR's funnel: the entry whose funnel holds x, to its end
            t = d.library
            settled = d.library_seed is None or self.rest_seeded or \
                self.kf_ticks >= d.library_seed.wait(self.seed_n, self.seed_ss)
            if self.lib_code == 0 and settled:
                v = t.V(x)
                self.lqr_inside = self.lqr_inside or v <= t.lqr_rho
                if v > (d.lqr_keep if self.lqr_inside else t.lqr_rho):
                    self.lib_code, self.lib_tick = t.select(x), 0
                    if self.lib_code == 0:
                        status |= S.LIBRARY_NONE
                    else:
                        self.lqr_inside = False
            if self.lib_code != 0:
                tracked = t.torques(self.lib_code, self.lib_tick, x)
                status |= S.LIBRARY_TRACKING
                self.lib_tick += 1
                if self.lib_tick >= t.ticks:
                    self.lib_code = 0
        if tracked is None:
            value = None if d.schedule is None else self.ramp_setpoint()
            u, st = lqr_control(d, x, value)
            status |= st
            if status & S.NUMERIC_FAULT:
                return self._safe(status)
        if d.leg is not None:
            M = motor_map(d, x[0])
            out = M @ u if tracked is None else tracked
            clipped = np.clip(out, -d.motor_limit, d.motor_limit)
            if np.any(clipped != out):
                status |= S.SATURATED
            out = clipped
            if d.contact is not None:
                out, st = keep_contact(d, x, M, out)
                status |= st
                if status & S.NUMERIC_FAULT:
                    return self._safe(status)
        else:
            out = u
        if d.slew_step is not None:
            limited = np.clip(out, self.out_prev - d.slew_step, self.out_prev + d.slew_step)
            if np.any(limited != out):
                status |= S.SLEW_LIMITED
            out = limited
        if not np.all(np.isfinite(out)):
            return self._safe(status | S.NUMERIC_FAULT)
        if d.kf is not None:  # predict with the input the motors deliver (as the header computes it)
            with np.errstate(over="ignore", invalid="ignore"):
                delivered = np.linalg.solve(M, out)
                if d.forward is None or self.lib_code == 0:   # nonlinear only while an entry is tracked
                    self.xhat = d.kf.Ad @ self.xhat + d.kf.Bd @ (delivered - d.u_eq)
                else:
                    self.xhat = self.xhat.copy()
                    self.xhat[: 2 * d.n] = rk4_tick(d.forward, d.x_eq + self.xhat[: 2 * d.n], delivered, 1.0 / d.rate) - d.x_eq
            self.kf_ticks = min(self.kf_ticks + 1, int(d.kf.L_ticks[-1]))
            if not np.all(np.isfinite(self.xhat)):
                return self._safe(status | S.NUMERIC_FAULT)
        self.out_prev = out.copy()
        return out, status


def rk4_tick(f, x, u, h: float) -> np.ndarray:
    """One classical RK4 step of x' = f(x, u) with u held (the header's nonlinear predictor)."""
    k1 = f(x, u)
    k2 = f(x + 0.5 * h * k1, u)
    k3 = f(x + 0.5 * h * k2, u)
    k4 = f(x + h * k3, u)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def keep_contact(d: StepDesign, x, M, out) -> tuple[np.ndarray, int]:
    """The header's contact stage: the torques nearest ``out`` that keep the toe's force in the
    cone and above the floor (design.contact.project); out unchanged and CONTACT_LOST when none
    does, NUMERIC_FAULT when the force is not finite."""
    with np.errstate(all="ignore"):
        G, g0 = d.ground_force(x, M)
    if not (np.all(np.isfinite(G)) and np.all(np.isfinite(g0))):
        return out, S.NUMERIC_FAULT
    p, ok = project(out, *admissible_rows(G, g0, d.contact))
    if not ok:
        return out, S.CONTACT_LOST
    return (p, S.CONTACT_LIMITED) if np.any(p != out) else (out, 0)
