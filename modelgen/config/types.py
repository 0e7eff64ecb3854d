"""The config's tables as frozen dataclasses, the TOML schema, and the defaults they name."""
from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, replace

import numpy as np

SCHEMA = {
    "model": str,
    "parameters": dict,
    "lqr": {"Q": list, "Q_diag": list, "x_max": list, "R": list, "R_diag": list, "u_max": list,
            "derivative_gain_cap": float, "gains": str, "apply_cap": bool, "derivative_cap_coordinates": list,
            "allow_unstable": bool},
    "firmware": {"rate_hz": float, "scalar": str, "prefix": str, "u_min": list, "u_max": list,
                 "velocity_filter_tau": float},
    "leg": {"legs": int, "motor_torque_limit": float},
    "safety": {"max_rate": list, "hold_ticks": int, "safe_output": list, "slew_rate": list, "window": list,
               "gate_sigmas": float},
    "encoder": {"counts_per_rev": int, "zero_count": list, "zero_angle": list, "direction": list},
    "simulation": {"t_final": float, "settle_time": float, "tol_q": dict, "fall_q": dict, "x0": dict,
                   "substeps": object, "substep_tol": float},
    "estimator": {"kind": str, "process_noise": list, "pitch_filter_tau": float, "gyro_noise_density": float,
                  "gyro_bias": float, "imu_noise_rms": float, "encoder_useful_bits": int, "predict": str},
    "schedule": {"parameter": str, "values": list, "checks_between": int, "max_rate": float},
    "contact": {"mu": float, "margin": float, "normal_floor": float},
    "library": {"file": str, "directions": list, "radii": list, "horizon": float, "knot_ticks": int,
                "plan_torque_limit": float, "plan_mu": float, "plan_normal_floor": float, "plan_reach_margin": float,
                "plan_mass_factor": float, "plan_max_pitch": float, "lqr_keep": float, "select": str},
}


ESTIMATORS = ("differences", "gyro", "kalman")
PREDICTIONS = ("linear", "nonlinear")   # the Kalman filter's predictor: Ad, Bd, or RK4 on the forward dynamics


PITCH_FILTER_TAU = 1.0  # s: the gyro kind's default complementary filter (and the report's gyro comparison)


FLOAT_SAFE = 1e30      # a float header's literals stay well below FLT_MAX (3.4e38), products included


HOLD_FRACTION = 0.25   # default tol_q: this fraction of the coordinate's weight scale (x_max)


FALL_MULTIPLE = 6.0    # default fall_q: this many times the weight scale


@dataclass(frozen=True)
class Simulation:
    """The [simulation] table, in coordinate order, defaults filled in. A coordinate's weight
    scale is its Bryson x_max, or 1/sqrt(Q_ii); with neither (Q_ii = 0) it has no default
    band or fall limit (inf: not checked)."""
    t_final: float | None          # s; None: the caller's default
    settle_time: float | None
    tol_q: tuple                   # "holds": |q - q_eq| within these over the settle window
    fall_q: tuple                  # "fell": |q - q_eq| beyond these
    x0: tuple                      # initial offset from the equilibrium, per state (SI)
    origin: dict                   # per key: "config" or how the default was derived
    substeps: int | str | None = None   # RK4 substeps per period, "auto", or None (the caller's default)
    substep_tol: float | None = None    # the tolerance of "auto" (simulation.SUBSTEP_TOL if None)


@dataclass(frozen=True)
class Contact:
    """The [contact] table: the step keeps the toe's ground force inside the friction cone
    mu - margin and above normal_floor (N), projecting the law's motor torques (design.contact)."""
    mu: float
    margin: float
    normal_floor: float


@dataclass(frozen=True)
class Library:
    """The [library] table: the trajectory library's file (design.library_table), resolved
    against the config's folder, and the plan settings `modelgen library` makes it with."""
    file: str                 # as written
    path: str                 # resolved
    settings: dict            # directions, radii (deg), horizon (s), knot_ticks, plan_torque_limit (N m), plan_mu, plan_normal_floor (N), plan_reach_margin (m), [plan_max_pitch (deg)], plan_mass_factor (only if not 1)
    # the step's, not the file's: once the LQR has acted with the estimate inside its funnel
    # (V <= lqr_rho) it keeps acting while V <= lqr_keep x lqr_rho (1: no band)
    lqr_keep: float = 1.0
    # the step's too: which entry of those whose funnels hold the estimate it tracks (LIBRARY_SELECT)
    select: str = "deepest"


LIBRARY_SELECT = ("deepest", "gentlest")   # design.library_table.select_ranks


@dataclass(frozen=True)
class Safety:
    """The controller step's fault contract (see the header's comment and the README)."""
    max_rate: np.ndarray | None     # per measured input, units/s: the plausibility gate (None: off)
    hold_ticks: int                 # rejected ticks that hold the last good state before the safe output
    safe_output: np.ndarray         # the command on a rejected input (motor torques, or u)
    slew_rate: np.ndarray | None    # per output, units/s (None: no slew limit)
    # per measured input, the half-width of its plausible window about its upright value (None:
    # no window); the stance models' default: each motor angle within half a turn, the pitch
    # within 90 deg of upright (WINDOW_DEFAULT)
    window: np.ndarray | None = None
    # the gate's noise allowance in standard deviations of a reading's difference (design.window:
    # times sqrt(2) times each reading's noise as the [estimator] states it; 0: no allowance)
    gate_sigmas: float = 0.0


@dataclass(frozen=True)
class Encoder:
    """Encoder counts -> angle: angle = zero_angle + direction * wrap(count - zero_count) * 2 pi / counts_per_rev."""
    counts_per_rev: int
    zero_count: tuple
    zero_angle: tuple
    direction: tuple


@dataclass(frozen=True)
class Estimator:
    """The [estimator] table (stance models): how the firmware estimates the state.
    differences: rates by filtered differences (the header's controller step); gyro: the pitch
    rate from the rate gyro, the pitch by a complementary filter (pitch_filter_tau); kalman: the
    steady-state Kalman filter of design.estimator (encoders, IMU pitch and gyro; process_noise:
    white accelerations per coordinate). The gyro's noise density and bias describe the sensor;
    the Kalman filter's measurement noise is the gyro's, the IMU pitch error imu_noise_rms and the
    encoders' with encoder_useful_bits of the [encoder]'s counts (defaults: the paper's 0.0723
    rad and 9 of 12 bits). predict (kalman): "linear", Ad xhat + Bd (u - u_eq); "nonlinear", one RK4
    tick of the model's forward dynamics from the estimate (an extended filter with the steady-state
    gain: right far from upright, where a trajectory library tracks; the same at upright)."""
    kind: str = "differences"
    process_noise: tuple | None = None
    pitch_filter_tau: float = 0.0
    gyro_noise_density: float = 0.0
    gyro_bias: float = 0.0
    imu_noise_rms: float = 0.0723
    encoder_useful_bits: int = 9
    predict: str = "linear"        # kalman: "nonlinear" predicts by one RK4 tick of the forward dynamics


@dataclass(frozen=True)
class Schedule:
    """The [schedule] table: LQR gains designed at each value of one parameter (the equilibrium
    leg length delta, say) and interpolated linearly between them in C, so the robot can stand
    at other heights; the sampled loop's stability is checked at every value and at
    checks_between points inside each interval."""
    parameter: str
    values: tuple
    checks_between: int = 4
    max_rate: float | None = None   # units/s the setpoint ramps at; None: from the closed loop (SETPOINT_LAG)


@dataclass(frozen=True)
class Config:
    source: str                 # file path, or "built-in NAME"
    text: str                   # the TOML text, for the provenance hash
    model_name: str
    parameters: dict            # name -> float, in the model's order
    Q: np.ndarray
    R: np.ndarray
    weights_rule: str           # how Q and R were given (for the report)
    derivative_gain_cap: float | None
    apply_cap: bool             # header uses the capped gains
    gains: str                  # "discrete" or "continuous": which K the header uses
    rate_hz: float
    scalar: str                 # "float" or "double"
    prefix: str
    u_min: np.ndarray
    u_max: np.ndarray
    legs: int | None
    motor_torque_limit: float | None
    velocity_filter_tau: float = 0.0  # s, the header's rate estimator (0: raw differences)
    safety: Safety | None = None      # None: the defaults of safety (gate off, hold 0, zero output)
    derivative_cap_coordinates: tuple | None = None  # indices whose rate gains the cap clips (None: all)
    encoder: Encoder | None = None
    simulation: Simulation | None = None
    estimator: Estimator = Estimator()
    schedule: Schedule | None = None
    allow_unstable: bool = False      # [lqr] allow_unstable: build a header whose sampled loop is unstable
    contact: Contact | None = None    # [contact]: the step keeps the toe's contact (None: it does not)
    library: Library | None = None    # [library]: the step tracks a trajectory library outside the LQR's set

    @property
    def rate_int(self) -> int:
        return int(self.rate_hz)

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def digest(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()[:16]

    def with_scalar(self, scalar: str) -> "Config":
        return replace(self, scalar=scalar)


# The stance models' plausibility window (half-widths about upright): the motor angles within half
# a turn (the [encoder] maps counts into half a turn each way of their zero, so no correct encoder
# chain reads beyond it), the pitch within 90 deg (the body horizontal: fall_q is 69 deg).
WINDOW_DEFAULT = np.array([math.pi, math.pi, math.pi / 2])
