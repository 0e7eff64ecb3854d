"""The optional tables ([simulation], [safety], [estimator], [schedule], [encoder]) and the
parameters, each checked against the model."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from modelgen.config.types import (ESTIMATORS, FALL_MULTIPLE, LIBRARY_SELECT, PREDICTIONS, HOLD_FRACTION, PITCH_FILTER_TAU, WINDOW_DEFAULT, Contact, Library,
                                   Encoder, Estimator, Safety, Schedule, Simulation)
from modelgen.config.values import number, quoted, state_value, vector
from modelgen.errors import InputError
from modelgen.spec import GYRO_BIAS, GYRO_NOISE_DENSITY
from modelgen.symbolic.kinematics import KinematicsError, check_geometry
from modelgen.symbolic.linearization import equilibrium_values
from modelgen.symbolic.model import Model


def check_parameters(model: Model, values: dict, where: str) -> dict:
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
        v = number(values[p.name], where, f"parameters.{p.name}")
        if p.symbol.is_positive and not v > 0:
            raise InputError(f"{where}: 'parameters.{p.name}' = {v:g} is not physical: "
                             f"{p.description} must be positive")
        if p.symbol.is_nonnegative and not v >= 0:
            raise InputError(f"{where}: 'parameters.{p.name}' = {v:g} is not physical: "
                             f"{p.description} must be non-negative")
        out[p.name] = v
    leg = model.extras.get("leg")
    if leg:
        L1, L2 = out[leg[0]], out[leg[1]]
        try:
            check_geometry(L1, L2)
        except KinematicsError as exc:
            raise InputError(f"{where}: 'parameters': {exc}") from None
        x_eq, _ = equilibrium_values(model, out)
        l_eq = float(x_eq[[q.name for q in model.coordinates].index(model.extras["leg_length"])])
        # strictly inside, with a margin that survives float rounding (the header checks in float)
        margin = 1e-6 * (L1 + L2)
        if not (L2 - L1 + margin < l_eq < L1 + L2 - margin):
            raise InputError(f"{where}: equilibrium leg length {l_eq:g} m (parameters) is not inside the leg's "
                             f"reach ({L2 - L1:g}, {L1 + L2:g}) m by at least {margin:g} m")
    return out


def read_simulation(table: dict, model: Model, lqr: dict, Q: np.ndarray, where: str) -> Simulation:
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
        times[key] = None if key not in table else number(table[key], where, f"simulation.{key}")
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
        value = state_value(model, k, v, f"{where}: 'simulation.x0'", offset=True)  # refuses a k that is not a state
        x0[states.index(k)] = value
    substeps = table.get("substeps")
    if substeps is not None and substeps != "auto" and not (isinstance(substeps, int) and not isinstance(substeps, bool)
                                                            and 1 <= substeps <= 64):
        raise InputError(f"{where}: 'simulation.substeps' must be an integer in [1, 64] or \"auto\", got {substeps!r}")
    tol = table.get("substep_tol")
    if tol is not None:
        tol = number(tol, where, "simulation.substep_tol")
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


def read_contact(table: dict, model: Model, limit, where: str) -> Contact:
    """[contact]: the toe's friction cone and normal-force floor the step keeps. Needs a stance
    model (5-bar leg, COM, total mass, gravity) and the motors' limit (the polygon's box)."""
    if not model.extras.get("leg") or model.com is None or model.total_mass is None or model.gravity is None:
        raise InputError(f"{where}: [contact] needs a stance model with a 5-bar leg, com, total_mass and gravity "
                         f"(model {model.name} has not)")
    if limit is None:
        raise InputError(f"{where}: [contact] needs 'leg.motor_torque_limit' (the torques it may choose from)")
    mu = number(table.get("mu", 0.8), where, "contact.mu")
    margin = number(table.get("margin", 0.05), where, "contact.margin")
    floor = number(table.get("normal_floor", 2.0), where, "contact.normal_floor")
    if not 0 < mu <= 5:
        raise InputError(f"{where}: 'contact.mu' must be in (0, 5], got {mu:g}")
    if not 0 <= margin < mu:
        raise InputError(f"{where}: 'contact.margin' must be in [0, contact.mu) = [0, {mu:g}), got {margin:g}")
    if not 0 <= floor <= 1e4:
        raise InputError(f"{where}: 'contact.normal_floor' must be in [0, 1e4] N, got {floor:g}")
    return Contact(mu, margin, floor)


def read_library(table: dict, model: Model, limit, contact, where: str) -> Library:
    """[library]: the trajectory library's file and its plan settings. Needs [contact] (the
    funnels are judged, and the step tracks, with the toe's contact kept) and the motors' limit."""
    if contact is None or limit is None:
        raise InputError(f"{where}: [library] needs [contact] and 'leg.motor_torque_limit' (its plans and funnels keep the toe's contact)")
    file = table.get("file")
    if not isinstance(file, str) or not file.strip() or any(not ch.isprintable() for ch in file):
        raise InputError(f"{where}: 'library.file' must name the library file in printable characters "
                         f"(e.g. \"minitaur_recovery.library.json\")")
    base = Path(where).parent if Path(where).is_file() else Path.cwd()
    dirs = [number(v, where, "library.directions") for v in table.get("directions", [22.5 * i for i in range(8)])]
    radii = [number(v, where, "library.radii") for v in table.get("radii", [3.0, 5.0])]
    if not dirs or len(dirs) > 64 or any(not 0 <= d < 360 for d in dirs):
        raise InputError(f"{where}: 'library.directions' must be 1 to 64 angles in [0, 360) deg")
    if not radii or len(radii) > 8 or any(not 0 < r <= 45 for r in radii) or radii != sorted(set(radii)):
        raise InputError(f"{where}: 'library.radii' must be 1 to 8 increasing radii in (0, 45] deg")
    horizon = number(table.get("horizon", 1.5), where, "library.horizon")
    if not 0.1 <= horizon <= 5.0:
        raise InputError(f"{where}: 'library.horizon' must be in [0.1, 5] s, got {horizon:g}")
    knot = table.get("knot_ticks", 20)
    if isinstance(knot, bool) or not isinstance(knot, int) or not 1 <= knot <= 100:
        raise InputError(f"{where}: 'library.knot_ticks' must be an integer in [1, 100], got {str(knot)[:20]}")
    torque = number(table.get("plan_torque_limit", 0.85 * limit), where, "library.plan_torque_limit")
    if not 0 < torque <= limit:
        raise InputError(f"{where}: 'library.plan_torque_limit' must be in (0, leg.motor_torque_limit = {limit:g}] N m, got {torque:g}")
    mu = number(table.get("plan_mu", 0.75 * contact.mu), where, "library.plan_mu")
    if not 0 < mu <= contact.mu:
        raise InputError(f"{where}: 'library.plan_mu' must be in (0, contact.mu = {contact.mu:g}], got {mu:g}")
    floor = number(table.get("plan_normal_floor", 10.0), where, "library.plan_normal_floor")
    if not contact.normal_floor <= floor <= 1e4:
        raise InputError(f"{where}: 'library.plan_normal_floor' must be in [contact.normal_floor = {contact.normal_floor:g}, 1e4] N, got {floor:g}")
    # the simulator calls a run fallen 1 cm inside the 5-bar's reach (fall_q l = 9 cm of its 10): the
    # plans keep 1.5 cm, where the tracking law still has leg force to act with
    reach = number(table.get("plan_reach_margin", 0.015), where, "library.plan_reach_margin")
    if not 0 <= reach <= 0.05:
        raise InputError(f"{where}: 'library.plan_reach_margin' must be in [0, 0.05] m, got {reach:g}")
    # the plans' body mass as a multiple of the config's m (the mass's uncertainty: plans for a heavier
    # body leave the tracking more torque where the body is lighter)
    mass = number(table.get("plan_mass_factor", 1.0), where, "library.plan_mass_factor")
    if not 0.5 <= mass <= 2.0:
        raise InputError(f"{where}: 'library.plan_mass_factor' must be in [0.5, 2], got {mass:g}")
    if mass != 1.0 and "m" not in [p.name for p in model.parameters]:
        raise InputError(f"{where}: 'library.plan_mass_factor' scales the parameter 'm'; model {model.name} has none")
    settings = {"directions": dirs, "radii": radii, "horizon": horizon, "knot_ticks": knot,
                "plan_torque_limit": torque, "plan_mu": mu, "plan_normal_floor": floor, "plan_reach_margin": reach}
    if mass != 1.0:   # (absent at 1: a library made before the key keeps its fingerprint)
        settings["plan_mass_factor"] = mass
    if "plan_max_pitch" in table:   # (absent unless given, likewise: the plans then keep the conservative
        # admissible set's pitch bound; a wider one lets them, and the funnels around them, reach farther)
        pitch = number(table["plan_max_pitch"], where, "library.plan_max_pitch")
        if not 0 < pitch <= 90:
            raise InputError(f"{where}: 'library.plan_max_pitch' must be in (0, 90] deg (|phi - 90 deg|), got {pitch:g}")
        settings["plan_max_pitch"] = pitch
    keep = number(table.get("lqr_keep", 1.0), where, "library.lqr_keep")
    if not 1.0 <= keep <= 100.0:
        raise InputError(f"{where}: 'library.lqr_keep' must be in [1, 100] (a multiple of the LQR's funnel level), got {keep:g}")
    select = table.get("select", "deepest")
    if select not in LIBRARY_SELECT:
        raise InputError(f"{where}: 'library.select' must be one of {', '.join(repr(s) for s in LIBRARY_SELECT)}, "
                         f"got {quoted(select)}")
    return Library(file, str(base / file), settings, keep, select)


# the gate's default noise allowance: a difference of two readings beyond 5 standard deviations
# of Gaussian noise happens once in 1.7e6 ticks (29 minutes at 1 kHz), and costs one held tick
GATE_SIGMAS_DEFAULT = 5.0


def read_safety(table: dict, model: Model, u_min, u_max, limit, where: str) -> Safety:
    meas, outs = measured_inputs(model), step_outputs(model)
    max_rate = None
    if "max_rate" in table:
        max_rate = vector(table["max_rate"], len(meas), where, "safety.max_rate")
        if np.any(max_rate <= 0) or np.any(max_rate > 1e6):
            raise InputError(f"{where}: 'safety.max_rate' entries must be in (0, 1e6] (units/s of {', '.join(meas)})")
    hold = table.get("hold_ticks", 0)
    if not 0 <= hold <= 1000:
        raise InputError(f"{where}: 'safety.hold_ticks' must be in [0, 1000], got {hold}")
    safe = np.zeros(len(outs))
    if "safe_output" in table:
        safe = vector(table["safe_output"], len(outs), where, "safety.safe_output")
    if model.extras.get("leg"):
        lim = limit if limit is not None else math.inf
        if np.any(np.abs(safe) > lim):
            raise InputError(f"{where}: 'safety.safe_output' (motor torques) exceeds 'leg.motor_torque_limit' {lim:g}")
    elif np.any(safe < u_min) or np.any(safe > u_max):
        raise InputError(f"{where}: 'safety.safe_output' lies outside [firmware.u_min, firmware.u_max]")
    slew = None
    if "slew_rate" in table:
        slew = vector(table["slew_rate"], len(outs), where, "safety.slew_rate")
        if np.any(slew <= 0):
            raise InputError(f"{where}: 'safety.slew_rate' entries must be positive (units/s of {', '.join(outs)})")
        if np.any(slew > 1e9):  # beyond it the per-tick step overflows a float literal
            raise InputError(f"{where}: 'safety.slew_rate' entries must be at most 1e9 (units/s of {', '.join(outs)})")
    window = WINDOW_DEFAULT if model.extras.get("leg") else None
    if "window" in table:
        window = vector(table["window"], len(meas), where, "safety.window")
        if np.any(window <= 0) or np.any(window > 1e6):  # beyond it a float header's bounds lose the centre
            raise InputError(f"{where}: 'safety.window' entries must be half-widths in (0, 1e6] (units of "
                             f"{', '.join(meas)}) about their upright values")
        if len(meas) >= 3 and model.extras.get("leg") and window[2] >= math.pi:
            raise InputError(f"{where}: 'safety.window' for phi must be below pi (half a turn either way of upright)")
    # a stance model's sensors are noisy (its [estimator] states how): by default the gate lets
    # through what that noise explains; a model without a noise statement gets no allowance
    sigmas = GATE_SIGMAS_DEFAULT if model.extras.get("leg") and max_rate is not None else 0.0
    if "gate_sigmas" in table:
        sigmas = number(table["gate_sigmas"], where, "safety.gate_sigmas")
        if not 0 <= sigmas <= 100:
            raise InputError(f"{where}: 'safety.gate_sigmas' must be in [0, 100] standard deviations, got {sigmas:g}")
        if sigmas > 0 and not model.extras.get("leg"):
            raise InputError(f"{where}: 'safety.gate_sigmas' needs the sensors' noise, which only a stance model's "
                             f"[estimator] states (model {model.name}); leave it out or set 0")
        if sigmas > 0 and max_rate is None:
            raise InputError(f"{where}: 'safety.gate_sigmas' widens the rate gate, which is off: set "
                             "'safety.max_rate' or leave it out")
    return Safety(max_rate, int(hold), safe, slew, None if window is None else np.asarray(window, float), sigmas)


def read_estimator(table: dict, model: Model, where: str, encoder=None, has_library: bool = False) -> Estimator:
    if not table:
        return Estimator()
    kind = table.get("kind", "differences")
    if kind not in ESTIMATORS:
        raise InputError(f"{where}: 'estimator.kind' must be one of {', '.join(ESTIMATORS)}, got {quoted(kind)}")
    if kind != "differences" and not model.extras.get("leg"):
        raise InputError(f"{where}: 'estimator.kind' = {kind!r} needs the stance model's IMU and gyro "
                         f"(model {model.name} has no 5-bar leg)")
    extra = {"differences": ("process_noise", "pitch_filter_tau", "gyro_noise_density", "gyro_bias", "imu_noise_rms",
                             "encoder_useful_bits", "predict"),
             "gyro": ("process_noise", "imu_noise_rms", "encoder_useful_bits", "predict"),
             "kalman": ("pitch_filter_tau",)}[kind]
    for key in extra:
        if key in table:
            raise InputError(f"{where}: 'estimator.{key}' does not apply to estimator.kind = {kind!r}")
    noise = None
    if kind == "kalman":
        if "process_noise" not in table:
            raise InputError(f"{where}: estimator.kind = 'kalman' needs 'estimator.process_noise' "
                             f"(white accelerations, one per coordinate: {', '.join(q.name for q in model.coordinates)})")
        noise = vector(table["process_noise"], len(model.coordinates), where, "estimator.process_noise")
        if np.any(noise <= 0) or np.any(noise > 1e6):
            raise InputError(f"{where}: 'estimator.process_noise' entries must be in (0, 1e6]")
        noise = tuple(float(v) for v in noise)
    tau = number(table.get("pitch_filter_tau", PITCH_FILTER_TAU if kind == "gyro" else 0.0), where,
                  "estimator.pitch_filter_tau")
    if kind == "gyro" and not 0 < tau <= 100:
        raise InputError(f"{where}: 'estimator.pitch_filter_tau' must be in (0, 100] s, got {tau:g}")
    density = number(table.get("gyro_noise_density", GYRO_NOISE_DENSITY), where, "estimator.gyro_noise_density")
    bias = number(table.get("gyro_bias", GYRO_BIAS), where, "estimator.gyro_bias")
    if not 0 <= density <= 1.0:
        raise InputError(f"{where}: 'estimator.gyro_noise_density' must be in [0, 1] rad/s/sqrt(Hz), got {density:g}")
    if not abs(bias) <= 1.0:
        raise InputError(f"{where}: 'estimator.gyro_bias' must be within +-1 rad/s, got {bias:g}")
    imu = number(table.get("imu_noise_rms", 0.0723), where, "estimator.imu_noise_rms")
    if not 0 < imu <= 1.0:
        raise InputError(f"{where}: 'estimator.imu_noise_rms' must be in (0, 1] rad, got {imu:g}")
    bits = table.get("encoder_useful_bits", 9)
    total = int(round(np.log2(encoder.counts_per_rev))) if encoder is not None else 12
    if isinstance(bits, bool) or not isinstance(bits, int) or not 1 <= bits <= total:
        raise InputError(f"{where}: 'estimator.encoder_useful_bits' must be a whole number in [1, {total}] "
                         f"(the encoders' {total} bits)")
    predict = table.get("predict", "linear")
    if predict not in PREDICTIONS:
        raise InputError(f"{where}: 'estimator.predict' must be one of {', '.join(PREDICTIONS)}, got {quoted(predict)}")
    if predict == "nonlinear" and not has_library:
        raise InputError(f"{where}: 'estimator.predict' = 'nonlinear' acts while a trajectory library entry is tracked: "
                         "it needs [library]")
    return Estimator(kind, noise, float(tau), float(density), float(bias), float(imu), int(bits), predict)


def read_schedule(table: dict, model: Model, params: dict, estimator, where: str) -> Schedule:
    for key in ("parameter", "values"):
        if key not in table:
            raise InputError(f"{where}: missing key 'schedule.{key}'")
    name = table["parameter"]
    if not isinstance(name, str) or name not in params:
        raise InputError(f"{where}: 'schedule.parameter' must name a parameter of {model.name} "
                         f"({', '.join(params)}), got {quoted(name)}")
    raw = table["values"]
    if not isinstance(raw, list) or not 2 <= len(raw) <= 64:
        raise InputError(f"{where}: 'schedule.values' must be a list of 2 to 64 numbers")
    values = vector(raw, len(raw), where, "schedule.values")
    if np.any(np.diff(values) <= 0):
        raise InputError(f"{where}: 'schedule.values' must be strictly increasing")
    nominal = params[name]
    if not values[0] <= nominal <= values[-1]:
        raise InputError(f"{where}: the config's {name} = {nominal:g} is outside the schedule "
                         f"[{values[0]:g}, {values[-1]:g}] (the controller starts there)")
    if model.extras.get("leg"):
        L1, L2 = (params[k] for k in model.extras["leg"])
        # the 5-bar maps need every scheduled equilibrium inside the leg's reach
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
        max_rate = number(table["max_rate"], where, "schedule.max_rate")
        if not 0 < max_rate <= 1e6:
            raise InputError(f"{where}: 'schedule.max_rate' must be in (0, 1e6] ({name} per s), got {max_rate:g}")
    return Schedule(name, tuple(float(v) for v in values), checks, max_rate)


def read_encoder(table: dict, model: Model, legs, where: str) -> Encoder:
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
    za = vector(table.get("zero_angle", [math.pi] * n), n, where, "encoder.zero_angle")
    if np.any(np.abs(za) > 100):
        raise InputError(f"{where}: 'encoder.zero_angle' entries must be angles in rad (|angle| <= 100)")
    return Encoder(int(cpr), tuple(int(c) for c in zc), tuple(float(a) for a in za), tuple(int(v) for v in d))
