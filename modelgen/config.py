"""Build configuration: a TOML file naming the model, parameter values, LQR weights
and firmware settings. Every problem is reported as one InputError line naming the
file and key; nothing is clamped or guessed."""
from __future__ import annotations

import hashlib
import math
import os
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from modelgen.errors import InputError
from modelgen.model import Model

SCHEMA = {
    "model": str,
    "parameters": dict,
    "lqr": {"Q": list, "Q_diag": list, "x_max": list, "R": list, "R_diag": list, "u_max": list,
            "derivative_gain_cap": float, "gains": str, "apply_cap": bool, "derivative_cap_coordinates": list,
            "allow_unstable": bool},
    "firmware": {"rate_hz": float, "scalar": str, "prefix": str, "u_min": list, "u_max": list,
                 "velocity_filter_tau": float},
    "leg": {"legs": int, "motor_torque_limit": float},
    "safety": {"max_rate": list, "hold_ticks": int, "safe_output": list, "slew_rate": list, "window": list},
    "encoder": {"counts_per_rev": int, "zero_count": list, "zero_angle": list, "direction": list},
    "simulation": {"t_final": float, "settle_time": float, "tol_q": dict, "fall_q": dict, "x0": dict,
                   "substeps": object, "substep_tol": float},
    "estimator": {"kind": str, "process_noise": list, "pitch_filter_tau": float, "gyro_noise_density": float,
                  "gyro_bias": float, "imu_noise_rms": float, "encoder_useful_bits": int},
    "schedule": {"parameter": str, "values": list, "checks_between": int, "max_rate": float},
}
ESTIMATORS = ("differences", "gyro", "kalman")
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
    rad and 9 of 12 bits)."""
    kind: str = "differences"
    process_noise: tuple | None = None
    pitch_filter_tau: float = 0.0
    gyro_noise_density: float = 0.0
    gyro_bias: float = 0.0
    imu_noise_rms: float = 0.0723
    encoder_useful_bits: int = 9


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
    safety: Safety | None = None      # None: the defaults of _safety (gate off, hold 0, zero output)
    derivative_cap_coordinates: tuple | None = None  # indices whose rate gains the cap clips (None: all)
    encoder: Encoder | None = None
    simulation: Simulation | None = None
    estimator: Estimator = Estimator()
    schedule: Schedule | None = None
    allow_unstable: bool = False      # [lqr] allow_unstable: build a header whose sampled loop is unstable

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
        from dataclasses import replace
        return replace(self, scalar=scalar)


def builtin_path(name: str) -> Path:
    """The built-in config of a model: examples/NAME.toml (in the checkout or the package)."""
    from modelgen import EXAMPLES
    return EXAMPLES / f"{name}.toml"


def read_text(path: str | Path) -> str:
    import stat
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError(f"{path}: config file not found") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read config: {exc.strerror}") from None
    if not stat.S_ISREG(st.st_mode):  # a FIFO or device would block or never end
        raise InputError(f"{path}: not a regular file")
    if st.st_size > 1 << 20:
        raise InputError(f"{path}: config is {st.st_size} bytes (at most 1 MiB)")
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: config file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read config: {exc}") from None


def parse_toml(text: str, where: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{where}: malformed TOML: {exc}") from None
    except RecursionError:
        raise InputError(f"{where}: malformed TOML: nested too deeply") from None
    except ValueError as exc:  # e.g. an integer of thousands of digits
        raise InputError(f"{where}: malformed TOML: {str(exc).splitlines()[0][:120]}") from None


def _check_keys(table: dict, schema: dict, where: str, prefix: str = "") -> None:
    for key, value in table.items():
        full = f"{prefix}{key}"
        if key not in schema:
            raise InputError(f"{where}: unknown key '{full}' (expected one of: {', '.join(schema)})")
        expected = schema[key]
        if isinstance(expected, dict):
            if not isinstance(value, dict):
                raise InputError(f"{where}: '{full}' must be a table")
            _check_keys(value, expected, where, full + ".")
        elif expected is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise InputError(f"{where}: '{full}' must be a number, got {type(value).__name__}")
        elif expected is int:
            if isinstance(value, bool) or not isinstance(value, int):
                raise InputError(f"{where}: '{full}' must be an integer, got {type(value).__name__}")
        elif expected is bool:
            if not isinstance(value, bool):
                raise InputError(f"{where}: '{full}' must be true or false, got {value!r}")
        elif expected is object:
            pass  # checked where it is read
        elif not isinstance(value, expected):
            raise InputError(f"{where}: '{full}' must be a {expected.__name__}, got {type(value).__name__}")


NUMBER_RANGE = (1e-100, 1e100)   # |value| of any config number (or exactly 0): beyond, LAPACK and float fail


def _number(value, where, key) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where}: '{key}' must be a number, got {str(value)[:40]!r}")
    try:
        v = float(value)
    except OverflowError:
        raise InputError(f"{where}: '{key}' is too large to be a number") from None
    if not math.isfinite(v):
        raise InputError(f"{where}: '{key}' must be finite, got {value!r}")
    if v != 0 and not (NUMBER_RANGE[0] <= abs(v) <= NUMBER_RANGE[1]):
        raise InputError(f"{where}: '{key}' = {v:g} is outside the supported magnitudes "
                         f"[{NUMBER_RANGE[0]:g}, {NUMBER_RANGE[1]:g}] (or 0)")
    return v


def _vector(value, n, where, key) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n:
        raise InputError(f"{where}: '{key}' must be a list of {n} numbers")
    return np.array([_number(v, where, f"{key}[{i}]") for i, v in enumerate(value)])


def _matrix(value, n, where, key) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n or not all(isinstance(r, list) for r in value):
        raise InputError(f"{where}: '{key}' must be a {n}x{n} matrix (list of {n} rows)")
    return np.array([_vector(r, n, where, f"{key}[{i}]") for i, r in enumerate(value)])


def _weight(lqr: dict, full: str, diag: str, bryson: str, n: int, where: str):
    given = [k for k in (full, diag, bryson) if k in lqr]
    if len(given) != 1:
        raise InputError(f"{where}: give exactly one of 'lqr.{full}', 'lqr.{diag}', 'lqr.{bryson}'"
                         + (f" (got {', '.join(given)})" if given else ""))
    key = given[0]
    if key == full:
        return _matrix(lqr[key], n, where, f"lqr.{key}"), "matrix"
    v = _vector(lqr[key], n, where, f"lqr.{key}")
    if key == diag:
        return np.diag(v), "diagonal"
    if np.any(v <= 0):
        raise InputError(f"{where}: 'lqr.{key}' entries must be positive (Bryson's rule divides by them)")
    return np.diag(1.0 / v**2), "Bryson"


def _check_parameters(model: Model, values: dict, where: str) -> dict:
    names = [p.name for p in model.parameters]
    unknown = [k for k in values if k not in names]
    if unknown:
        raise InputError(f"{where}: unknown parameter 'parameters.{unknown[0]}' for model {model.name} "
                         f"(parameters: {', '.join(names)})")
    missing = [k for k in names if k not in values]
    if missing:
        raise InputError(f"{where}: missing parameter 'parameters.{missing[0]}' for model {model.name}")
    out = {}
    for p in model.parameters:
        v = _number(values[p.name], where, f"parameters.{p.name}")
        if p.symbol.is_positive and not v > 0:
            raise InputError(f"{where}: 'parameters.{p.name}' = {v:g} is not physical: "
                             f"{p.description} must be positive")
        if p.symbol.is_nonnegative and not v >= 0:
            raise InputError(f"{where}: 'parameters.{p.name}' = {v:g} is not physical: "
                             f"{p.description} must be non-negative")
        out[p.name] = v
    leg = model.extras.get("leg")
    if leg:
        from modelgen.kinematics import KinematicsError, check_geometry
        L1, L2 = out[leg[0]], out[leg[1]]
        try:
            check_geometry(L1, L2)
        except KinematicsError as exc:
            raise InputError(f"{where}: 'parameters': {exc}") from None
        from modelgen.linearization import equilibrium_values
        x_eq, _ = equilibrium_values(model, out)
        l_eq = float(x_eq[[q.name for q in model.coordinates].index(model.extras["leg_length"])])
        # strictly inside, with a margin that survives float rounding (the header checks in float)
        margin = 1e-6 * (L1 + L2)
        if not (L2 - L1 + margin < l_eq < L1 + L2 - margin):
            raise InputError(f"{where}: equilibrium leg length {l_eq:g} m (parameters) is not inside the leg's "
                             f"reach ({L2 - L1:g}, {L1 + L2:g}) m by at least {margin:g} m")
    return out


def load(model: Model, text: str, where: str) -> Config:
    """A config from TOML text; ``where`` names it in error messages."""
    return load_data(model, parse_toml(text, where), where, text)


def load_data(model: Model, data: dict, where: str, text: str) -> Config:
    """A config from parsed tables; ``text`` is what its provenance hash covers."""
    _check_keys(data, SCHEMA, where)
    if "model" in data and data["model"] != model.name:
        raise InputError(f"{where}: 'model' is {data['model']!r} but the model given is {model.name!r}")
    for table in ("parameters", "lqr", "firmware"):
        if table not in data:
            raise InputError(f"{where}: missing table [{table}]")
    params = _check_parameters(model, data["parameters"], where)
    n, k = len(model.states), len(model.inputs)
    lqr, fw = data["lqr"], data["firmware"]
    Q, q_rule = _weight(lqr, "Q", "Q_diag", "x_max", n, where)
    R, r_rule = _weight(lqr, "R", "R_diag", "u_max", k, where)
    if not np.allclose(Q, Q.T, rtol=0, atol=1e-12 * max(1.0, np.abs(Q).max())):
        raise InputError(f"{where}: 'lqr.Q' is not symmetric")
    if np.linalg.eigvalsh(Q).min() < -1e-12 * max(1.0, np.abs(Q).max()):
        raise InputError(f"{where}: 'lqr.Q' is not positive semidefinite "
                         f"(smallest eigenvalue {np.linalg.eigvalsh(Q).min():g})")
    if not np.allclose(R, R.T, rtol=0, atol=1e-12 * max(1.0, np.abs(R).max())):
        raise InputError(f"{where}: 'lqr.R' is not symmetric")
    if np.linalg.eigvalsh(R).min() <= 0:
        raise InputError(f"{where}: 'lqr.R' is not positive definite "
                         f"(smallest eigenvalue {np.linalg.eigvalsh(R).min():g})")
    cap = lqr.get("derivative_gain_cap")
    if cap is not None and not (math.isfinite(cap) and cap > 0):
        raise InputError(f"{where}: 'lqr.derivative_gain_cap' must be a positive number")
    apply_cap = lqr.get("apply_cap", False)
    allow_unstable = lqr.get("allow_unstable", False)
    if apply_cap and cap is None:
        raise InputError(f"{where}: 'lqr.apply_cap' needs 'lqr.derivative_gain_cap'")
    cap_coords = None
    if "derivative_cap_coordinates" in lqr:
        names = [q.name for q in model.coordinates]
        given = lqr["derivative_cap_coordinates"]
        if not given or not all(isinstance(g, str) and g in names for g in given) or len(set(given)) != len(given):
            raise InputError(f"{where}: 'lqr.derivative_cap_coordinates' must list distinct coordinates of "
                             f"{model.name} ({', '.join(names)})")
        cap_coords = tuple(names.index(g) for g in given)
    gains = lqr.get("gains", "discrete")
    if gains not in ("discrete", "continuous"):
        raise InputError(f"{where}: 'lqr.gains' must be \"discrete\" or \"continuous\", got {gains!r}")
    for key in ("rate_hz", "scalar", "prefix", "u_min", "u_max"):
        if key not in fw:
            raise InputError(f"{where}: missing key 'firmware.{key}'")
    rate = _number(fw["rate_hz"], where, "firmware.rate_hz")
    if rate <= 0:
        raise InputError(f"{where}: 'firmware.rate_hz' must be positive, got {rate:g}")
    if rate != int(rate) or rate > 1e6:
        raise InputError(f"{where}: 'firmware.rate_hz' must be a whole number of Hz up to 1e6, got {rate:g} "
                         "(firmware checks its tick rate against <PREFIX>_RATE_HZ at compile time)")
    if fw["scalar"] not in ("float", "double"):
        raise InputError(f"{where}: 'firmware.scalar' must be \"float\" or \"double\", got {fw['scalar']!r}")
    prefix = fw["prefix"]
    from modelgen.identifiers import identifier_problem
    why = identifier_problem(prefix)
    if why:
        raise InputError(f"{where}: 'firmware.prefix' {_quoted(prefix)} {why}")
    if len(prefix) > 40:
        raise InputError(f"{where}: 'firmware.prefix' is {len(prefix)} characters (at most 40)")
    u_min = _vector(fw["u_min"], k, where, "firmware.u_min")
    u_max = _vector(fw["u_max"], k, where, "firmware.u_max")
    from modelgen.linearization import equilibrium_values
    _, u_eqs = equilibrium_values(model, params)
    for i, u in enumerate(model.inputs):
        if not u_min[i] < u_max[i]:
            raise InputError(f"{where}: 'firmware.u_min[{i}]' must be below 'firmware.u_max[{i}]' ({u.name})")
        u_eq = float(u_eqs[i])
        if not u_min[i] <= u_eq <= u_max[i]:
            raise InputError(f"{where}: holding input {u.name} = {u_eq:g} lies outside "
                             f"[firmware.u_min[{i}], firmware.u_max[{i}]] = [{u_min[i]:g}, {u_max[i]:g}]")
    tau_f = _number(fw.get("velocity_filter_tau", 0.0), where, "firmware.velocity_filter_tau")
    if not 0 <= tau_f <= 10.0:
        raise InputError(f"{where}: 'firmware.velocity_filter_tau' must be in [0, 10] s, got {tau_f:g}")
    leg = data.get("leg", {})
    legs = leg.get("legs")
    if legs is not None and not 1 <= legs <= 8:
        raise InputError(f"{where}: 'leg.legs' must be in [1, 8], got {legs}")
    limit = leg.get("motor_torque_limit")
    if limit is not None and not (math.isfinite(limit) and limit > 0):
        raise InputError(f"{where}: 'leg.motor_torque_limit' must be a positive number")
    if leg and not model.extras.get("leg"):
        raise InputError(f"{where}: [leg] given but model {model.name} has no 5-bar leg")
    safety = _safety(data.get("safety", {}), model, u_min, u_max, limit, where)
    encoder = _encoder(data["encoder"], model, legs, where) if "encoder" in data else None
    simulation = _simulation(data.get("simulation", {}), model, lqr, Q, where)
    estimator = _estimator(data.get("estimator", {}), model, where, encoder)
    schedule = _schedule(data["schedule"], model, params, estimator, where) if "schedule" in data else None
    if fw["scalar"] == "float":
        big = [(f"firmware.u_min[{i}]", v) for i, v in enumerate(u_min)] + \
              [(f"firmware.u_max[{i}]", v) for i, v in enumerate(u_max)] + \
              [(f"parameters.{k}", v) for k, v in params.items()]
        for key, v in big:
            if abs(v) > FLOAT_SAFE:
                raise InputError(f"{where}: '{key}' = {v:g} does not fit the float header (|value| <= {FLOAT_SAFE:g})")
    return Config(where, text, model.name, params, Q, R, f"Q: {q_rule}, R: {r_rule}",
                  None if cap is None else float(cap), apply_cap, gains, rate, fw["scalar"], prefix,
                  u_min, u_max, legs, None if limit is None else float(limit), tau_f, safety=safety, encoder=encoder,
                  derivative_cap_coordinates=cap_coords, simulation=simulation, estimator=estimator, schedule=schedule,
                  allow_unstable=bool(allow_unstable))


def _quoted(text) -> str:
    """A user's string quoted for a one-line message (control characters escaped)."""
    return repr(str(text)[:80])


def state_value(model: Model, name: str, value, where: str) -> float:
    """A state offset: a number (SI), or for an angle (unit rad, or rad/s for its rate) a
    string like "5 deg" ("5 deg/s")."""
    states = [s.name for s in model.states]
    if name not in states:
        raise InputError(f"{where}: {name!r} is not a state of {model.name} (states: {', '.join(states)})")
    i = states.index(name)
    n = len(model.coordinates)
    unit = (model.coordinate_units or ("",) * n)[i % n]
    if isinstance(value, str):
        m = re.fullmatch(r"\s*([-+0-9.eE]+)\s*(deg|deg/s)\s*", value)
        want = "deg" if i < n else "deg/s"
        if not m or m.group(2) != want or unit != "rad":
            raise InputError(f"{where}: {name} = {value!r}: give a number in SI units"
                             + (f" or a string like \"5 {want}\"" if unit == "rad" else f" ({unit or 'SI'})"))
        try:
            return math.radians(_number(float(m.group(1)), where, name))
        except ValueError:
            raise InputError(f"{where}: {name} = {value!r} is not a number of degrees") from None
    return _number(value, where, name)


def _simulation(table: dict, model: Model, lqr: dict, Q: np.ndarray, where: str) -> Simulation:
    n = len(model.coordinates)
    names = [q.name for q in model.coordinates]
    if "x_max" in lqr:
        scale, how = [float(v) for v in lqr["x_max"][:n]], "lqr.x_max"
    else:
        scale = [1 / math.sqrt(Q[i, i]) if Q[i, i] > 0 else math.inf for i in range(n)]
        how = "1/sqrt(Q_ii)"
    origin = {}
    times = {}
    for key in ("t_final", "settle_time"):
        times[key] = None if key not in table else _number(table[key], where, f"simulation.{key}")
        if times[key] is not None and not times[key] > 0:
            raise InputError(f"{where}: 'simulation.{key}' must be positive")
    if times["t_final"] is not None and times["t_final"] > 3600:
        raise InputError(f"{where}: 'simulation.t_final' = {times['t_final']:g} s is too long (at most 3600 s)")
    bands = {}
    for key, factor in (("tol_q", HOLD_FRACTION), ("fall_q", FALL_MULTIPLE)):
        given = table.get(key, {})
        for k in given:
            if k not in names:
                raise InputError(f"{where}: 'simulation.{key}.{k}': not a coordinate of {model.name} "
                                 f"({', '.join(names)})")
        bands[key] = tuple(state_value(model, k, given[k], f"{where}: 'simulation.{key}'") if k in given
                           else factor * scale[i] for i, k in enumerate(names))
        if any(not v > 0 for v in bands[key]):
            raise InputError(f"{where}: 'simulation.{key}' values must be positive")
        origin[key] = {k: "config" if k in given else f"{factor:g} x {how}" for k in names}
    bad = [k for k, t, f in zip(names, bands["tol_q"], bands["fall_q"]) if not t < f]
    if bad:
        raise InputError(f"{where}: 'simulation.tol_q.{bad[0]}' must be below 'simulation.fall_q.{bad[0]}'")
    x0 = [0.0] * (2 * n)
    states = [s.name for s in model.states]
    for k, v in table.get("x0", {}).items():
        value = state_value(model, k, v, f"{where}: 'simulation.x0'")  # refuses a k that is not a state
        x0[states.index(k)] = value
    substeps = table.get("substeps")
    if substeps is not None and substeps != "auto" and not (isinstance(substeps, int) and not isinstance(substeps, bool)
                                                            and 1 <= substeps <= 64):
        raise InputError(f"{where}: 'simulation.substeps' must be an integer in [1, 64] or \"auto\", got {substeps!r}")
    tol = table.get("substep_tol")
    if tol is not None:
        tol = _number(tol, where, "simulation.substep_tol")
        if not 0 < tol < 1:
            raise InputError(f"{where}: 'simulation.substep_tol' must be in (0, 1), got {tol:g}")
    return Simulation(times["t_final"], times["settle_time"], bands["tol_q"], bands["fall_q"], tuple(x0), origin,
                      substeps, tol)


def measured_inputs(model: Model) -> list[str]:
    """What the controller step measures: motor angles and the remaining coordinates for a
    model with a 5-bar leg (whose (l, gamma) the leg map computes), else the coordinates."""
    names = [q.name for q in model.coordinates]
    if model.extras.get("leg"):
        return ["theta1", "theta2"] + names[2:]
    return names


def step_outputs(model: Model) -> list[str]:
    """What the controller step commands: per-leg motor torques, or the model's inputs."""
    return ["tau1", "tau2"] if model.extras.get("leg") else [u.name for u in model.inputs]


def _safety(table: dict, model: Model, u_min, u_max, limit, where: str) -> Safety:
    meas, outs = measured_inputs(model), step_outputs(model)
    max_rate = None
    if "max_rate" in table:
        max_rate = _vector(table["max_rate"], len(meas), where, "safety.max_rate")
        if np.any(max_rate <= 0) or np.any(max_rate > 1e6):
            raise InputError(f"{where}: 'safety.max_rate' entries must be in (0, 1e6] (units/s of {', '.join(meas)})")
    hold = table.get("hold_ticks", 0)
    if not 0 <= hold <= 1000:
        raise InputError(f"{where}: 'safety.hold_ticks' must be in [0, 1000], got {hold}")
    safe = np.zeros(len(outs))
    if "safe_output" in table:
        safe = _vector(table["safe_output"], len(outs), where, "safety.safe_output")
    if model.extras.get("leg"):
        lim = limit if limit is not None else math.inf
        if np.any(np.abs(safe) > lim):
            raise InputError(f"{where}: 'safety.safe_output' (motor torques) exceeds 'leg.motor_torque_limit' {lim:g}")
    elif np.any(safe < u_min) or np.any(safe > u_max):
        raise InputError(f"{where}: 'safety.safe_output' lies outside [firmware.u_min, firmware.u_max]")
    slew = None
    if "slew_rate" in table:
        slew = _vector(table["slew_rate"], len(outs), where, "safety.slew_rate")
        if np.any(slew <= 0):
            raise InputError(f"{where}: 'safety.slew_rate' entries must be positive (units/s of {', '.join(outs)})")
        if np.any(slew > 1e9):  # beyond it the per-tick step overflows a float literal
            raise InputError(f"{where}: 'safety.slew_rate' entries must be at most 1e9 (units/s of {', '.join(outs)})")
    window = WINDOW_DEFAULT if model.extras.get("leg") else None
    if "window" in table:
        window = _vector(table["window"], len(meas), where, "safety.window")
        if np.any(window <= 0) or np.any(window > 1e6):  # beyond it a float header's bounds lose the centre
            raise InputError(f"{where}: 'safety.window' entries must be half-widths in (0, 1e6] (units of "
                             f"{', '.join(meas)}) about their upright values")
        if len(meas) >= 3 and model.extras.get("leg") and window[2] >= math.pi:
            raise InputError(f"{where}: 'safety.window' for phi must be below pi (half a turn either way of upright)")
    return Safety(max_rate, int(hold), safe, slew, None if window is None else np.asarray(window, float))


# The stance models' plausibility window (half-widths about upright): the motor angles within half
# a turn (the [encoder] maps counts into half a turn each way of their zero, so no correct encoder
# chain reads beyond it), the pitch within 90 deg (the body horizontal: fall_q is 69 deg).
WINDOW_DEFAULT = np.array([math.pi, math.pi, math.pi / 2])


def _estimator(table: dict, model: Model, where: str, encoder=None) -> Estimator:
    if not table:
        return Estimator()
    from modelgen.simulation import GYRO_BIAS, GYRO_NOISE_DENSITY
    kind = table.get("kind", "differences")
    if kind not in ESTIMATORS:
        raise InputError(f"{where}: 'estimator.kind' must be one of {', '.join(ESTIMATORS)}, got {_quoted(kind)}")
    if kind != "differences" and not model.extras.get("leg"):
        raise InputError(f"{where}: 'estimator.kind' = {kind!r} needs the stance model's IMU and gyro "
                         f"(model {model.name} has no 5-bar leg)")
    extra = {"differences": ("process_noise", "pitch_filter_tau", "gyro_noise_density", "gyro_bias", "imu_noise_rms",
                             "encoder_useful_bits"),
             "gyro": ("process_noise", "imu_noise_rms", "encoder_useful_bits"), "kalman": ("pitch_filter_tau",)}[kind]
    for key in extra:
        if key in table:
            raise InputError(f"{where}: 'estimator.{key}' does not apply to estimator.kind = {kind!r}")
    noise = None
    if kind == "kalman":
        if "process_noise" not in table:
            raise InputError(f"{where}: estimator.kind = 'kalman' needs 'estimator.process_noise' "
                             f"(white accelerations, one per coordinate: {', '.join(q.name for q in model.coordinates)})")
        noise = _vector(table["process_noise"], len(model.coordinates), where, "estimator.process_noise")
        if np.any(noise <= 0) or np.any(noise > 1e6):
            raise InputError(f"{where}: 'estimator.process_noise' entries must be in (0, 1e6]")
        noise = tuple(float(v) for v in noise)
    tau = _number(table.get("pitch_filter_tau", PITCH_FILTER_TAU if kind == "gyro" else 0.0), where,
                  "estimator.pitch_filter_tau")
    if kind == "gyro" and not 0 < tau <= 100:
        raise InputError(f"{where}: 'estimator.pitch_filter_tau' must be in (0, 100] s, got {tau:g}")
    density = _number(table.get("gyro_noise_density", GYRO_NOISE_DENSITY), where, "estimator.gyro_noise_density")
    bias = _number(table.get("gyro_bias", GYRO_BIAS), where, "estimator.gyro_bias")
    if not 0 <= density <= 1.0:
        raise InputError(f"{where}: 'estimator.gyro_noise_density' must be in [0, 1] rad/s/sqrt(Hz), got {density:g}")
    if not abs(bias) <= 1.0:
        raise InputError(f"{where}: 'estimator.gyro_bias' must be within +-1 rad/s, got {bias:g}")
    imu = _number(table.get("imu_noise_rms", 0.0723), where, "estimator.imu_noise_rms")
    if not 0 < imu <= 1.0:
        raise InputError(f"{where}: 'estimator.imu_noise_rms' must be in (0, 1] rad, got {imu:g}")
    bits = table.get("encoder_useful_bits", 9)
    total = int(round(np.log2(encoder.counts_per_rev))) if encoder is not None else 12
    if isinstance(bits, bool) or not isinstance(bits, int) or not 1 <= bits <= total:
        raise InputError(f"{where}: 'estimator.encoder_useful_bits' must be a whole number in [1, {total}] "
                         f"(the encoders' {total} bits)")
    return Estimator(kind, noise, float(tau), float(density), float(bias), float(imu), int(bits))


def _schedule(table: dict, model: Model, params: dict, estimator, where: str) -> Schedule:
    for key in ("parameter", "values"):
        if key not in table:
            raise InputError(f"{where}: missing key 'schedule.{key}'")
    name = table["parameter"]
    if not isinstance(name, str) or name not in params:
        raise InputError(f"{where}: 'schedule.parameter' must name a parameter of {model.name} "
                         f"({', '.join(params)}), got {_quoted(name)}")
    raw = table["values"]
    if not isinstance(raw, list) or not 2 <= len(raw) <= 64:
        raise InputError(f"{where}: 'schedule.values' must be a list of 2 to 64 numbers")
    values = _vector(raw, len(raw), where, "schedule.values")
    if np.any(np.diff(values) <= 0):
        raise InputError(f"{where}: 'schedule.values' must be strictly increasing")
    nominal = params[name]
    if not values[0] <= nominal <= values[-1]:
        raise InputError(f"{where}: the config's {name} = {nominal:g} is outside the schedule "
                         f"[{values[0]:g}, {values[-1]:g}] (the controller starts there)")
    if model.extras.get("leg"):
        L1, L2 = (params[k] for k in model.extras["leg"])
        # the 5-bar maps need every scheduled equilibrium inside the leg's reach
        from modelgen.linearization import equilibrium_values
        il = [q.name for q in model.coordinates].index(model.extras["leg_length"])
        for v in values:
            l_eq = float(equilibrium_values(model, {**params, name: float(v)})[0][il])
            if not L2 - L1 < l_eq < L1 + L2:
                raise InputError(f"{where}: at {name} = {v:g} the equilibrium leg length {l_eq:g} m is outside the "
                                 f"leg's reach ({L2 - L1:g}, {L1 + L2:g}) m")
    if model.extras.get("leg") and name in model.extras["leg"]:
        raise InputError(f"{where}: 'schedule.parameter' = {name!r} is a 5-bar link length: the header's leg maps "
                         "are generated for one geometry")
    if estimator.kind == "kalman":
        raise InputError(f"{where}: [schedule] with estimator.kind = 'kalman' is not supported (the filter's model "
                         "is designed at one equilibrium)")
    checks = table.get("checks_between", 4)
    if isinstance(checks, bool) or not isinstance(checks, int) or not 1 <= checks <= 100:
        raise InputError(f"{where}: 'schedule.checks_between' must be a whole number in [1, 100]")
    max_rate = None
    if "max_rate" in table:
        max_rate = _number(table["max_rate"], where, "schedule.max_rate")
        if not 0 < max_rate <= 1e6:
            raise InputError(f"{where}: 'schedule.max_rate' must be in (0, 1e6] ({name} per s), got {max_rate:g}")
    return Schedule(name, tuple(float(v) for v in values), checks, max_rate)


def _encoder(table: dict, model: Model, legs, where: str) -> Encoder:
    for key in ("counts_per_rev", "zero_count", "direction"):
        if key not in table:
            raise InputError(f"{where}: missing key 'encoder.{key}'")
    cpr = table["counts_per_rev"]
    if not 2 <= cpr <= 2**24:
        raise InputError(f"{where}: 'encoder.counts_per_rev' must be in [2, 2^24], got {cpr}")
    zc = table["zero_count"]
    n = len(zc) if isinstance(zc, list) else 0
    if model.extras.get("leg") and n != 2 * (legs or 1):
        raise InputError(f"{where}: 'encoder.zero_count' must list {2 * (legs or 1)} counts (2 motors per leg)")
    if n < 1 or not all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c < cpr for c in zc):
        raise InputError(f"{where}: 'encoder.zero_count' must be a list of integer counts in [0, counts_per_rev)")
    d = table["direction"]
    if not isinstance(d, list) or len(d) != n or not all(v in (1, -1) and not isinstance(v, bool) for v in d):
        raise InputError(f"{where}: 'encoder.direction' must be a list of {n} entries, each 1 or -1")
    za = _vector(table.get("zero_angle", [math.pi] * n), n, where, "encoder.zero_angle")
    if np.any(np.abs(za) > 100):
        raise InputError(f"{where}: 'encoder.zero_angle' entries must be angles in rad (|angle| <= 100)")
    return Encoder(int(cpr), tuple(int(c) for c in zc), tuple(float(a) for a in za), tuple(int(v) for v in d))


def model_name_in(text: str, where: str) -> str | None:
    name = parse_toml(text, where).get("model")
    if name is not None and not isinstance(name, str):
        raise InputError(f"{where}: 'model' must be a string")
    return name


def load_for(config_path: str | None, model_file: str | None) -> tuple[Model, Config]:
    """Resolve the model and config from CLI arguments (defaults: built-in minitaur)."""
    from modelgen import models

    if config_path is None and model_file is not None and models.is_builtin(model_file):
        return models.get(model_file), builtin(model_file)  # --model NAME: a built-in with its config
    if model_file is not None and not (model_file.endswith(".py") or "/" in model_file):
        models.get(model_file)  # not a file path and not a built-in name: "unknown model ..."
    if config_path is None:
        if model_file is not None:
            raise InputError(f"{model_file}: a model file needs a CONFIG with its parameter values")
        where, text = "built-in minitaur config", builtin_path("minitaur").read_text(encoding="utf-8")
    else:
        where, text = str(config_path), read_text(config_path)
    if model_file is not None and models.is_builtin(model_file):
        model = models.get(model_file)
    elif model_file is not None:
        model = models.load_file(model_file)
    else:
        name = model_name_in(text, where)
        if name is None:
            raise InputError(f"{where}: missing key 'model' (or pass --model FILE)")
        try:
            model = models.get(name)
        except InputError as exc:
            raise InputError(f"{where}: 'model': {exc}") from None
    return model, load(model, text, where)


def builtin(name: str) -> Config:
    """A model's built-in default config, if it ships one."""
    from modelgen import models
    return load(models.get(name), builtin_text(name), f"built-in {name} config")


def builtin_text(name: str) -> str:
    """The built-in config's TOML text (generated for the cart_pendulum_N family)."""
    from modelgen import models
    m = models.FAMILY.fullmatch(name)
    if m and models.is_builtin(name):
        return models.cart_pendulum.config_text(int(m.group(1)))
    path = builtin_path(name)
    if not path.is_file():
        raise InputError(f"model {name} has no built-in config")
    return path.read_text(encoding="utf-8")
