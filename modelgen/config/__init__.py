"""Build configuration: a TOML file naming the model, parameter values, LQR weights
and firmware settings. Every problem is reported as one InputError line naming the
file and key; nothing is clamped or guessed."""
from __future__ import annotations

import math

import numpy as np

from modelgen.config.tables import (check_parameters, measured_inputs, read_contact, read_encoder, read_library,  # noqa: F401
                                    read_estimator, read_safety, read_schedule, read_simulation, step_outputs)
from modelgen.config.types import (ESTIMATORS, FALL_MULTIPLE, FLOAT_SAFE, HOLD_FRACTION, PITCH_FILTER_TAU,  # noqa: F401
                                   SCHEMA, WINDOW_DEFAULT, Config, Encoder, Estimator, Safety, Schedule, Simulation)
from modelgen.config.values import (NUMBER_RANGE, builtin_path, check_keys, number, parse_toml, quoted,  # noqa: F401
                                    read_text, state_value, vector, weight)
from modelgen.errors import InputError
from modelgen.identifiers import identifier_problem
from modelgen.symbolic import models
from modelgen.symbolic.linearization import equilibrium_values
from modelgen.symbolic.model import Model


def load(model: Model, text: str, where: str) -> Config:
    """A config from TOML text; ``where`` names it in error messages."""
    return load_data(model, parse_toml(text, where), where, text)


def load_data(model: Model, data: dict, where: str, text: str) -> Config:
    """A config from parsed tables; ``text`` is what its provenance hash covers."""
    check_keys(data, SCHEMA, where)
    if "model" in data and data["model"] != model.name:
        raise InputError(f"{where}: 'model' is {data['model']!r} but the model given is {model.name!r}")
    for table in ("parameters", "lqr", "firmware"):
        if table not in data:
            raise InputError(f"{where}: missing table [{table}]")
    params = check_parameters(model, data["parameters"], where)
    n, k = len(model.states), len(model.inputs)
    lqr, fw = data["lqr"], data["firmware"]
    Q, q_rule = weight(lqr, "Q", "Q_diag", "x_max", n, where)
    R, r_rule = weight(lqr, "R", "R_diag", "u_max", k, where)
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
    rate = number(fw["rate_hz"], where, "firmware.rate_hz")
    if rate <= 0:
        raise InputError(f"{where}: 'firmware.rate_hz' must be positive, got {rate:g}")
    if rate != int(rate) or rate > 1e6:
        raise InputError(f"{where}: 'firmware.rate_hz' must be a whole number of Hz up to 1e6, got {rate:g} "
                         "(firmware checks its tick rate against <PREFIX>_RATE_HZ at compile time)")
    if fw["scalar"] not in ("float", "double"):
        raise InputError(f"{where}: 'firmware.scalar' must be \"float\" or \"double\", got {fw['scalar']!r}")
    prefix = fw["prefix"]
    why = identifier_problem(prefix)
    if why:
        raise InputError(f"{where}: 'firmware.prefix' {quoted(prefix)} {why}")
    if prefix == "mg" or prefix.startswith("mg_"):
        raise InputError(f"{where}: 'firmware.prefix' {quoted(prefix)} is reserved: the simulator's own C names "
                         "begin with mg_ (its plant header is mg_plant)")
    if len(prefix) > 40:
        raise InputError(f"{where}: 'firmware.prefix' is {len(prefix)} characters (at most 40)")
    u_min = vector(fw["u_min"], k, where, "firmware.u_min")
    u_max = vector(fw["u_max"], k, where, "firmware.u_max")
    _, u_eqs = equilibrium_values(model, params)
    for i, u in enumerate(model.inputs):
        if not u_min[i] < u_max[i]:
            raise InputError(f"{where}: 'firmware.u_min[{i}]' must be below 'firmware.u_max[{i}]' ({u.name})")
        u_eq = float(u_eqs[i])
        if not u_min[i] <= u_eq <= u_max[i]:
            raise InputError(f"{where}: holding input {u.name} = {u_eq:g} lies outside "
                             f"[firmware.u_min[{i}], firmware.u_max[{i}]] = [{u_min[i]:g}, {u_max[i]:g}]")
    tau_f = number(fw.get("velocity_filter_tau", 0.0), where, "firmware.velocity_filter_tau")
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
    safety = read_safety(data.get("safety", {}), model, u_min, u_max, limit, where)
    contact = read_contact(data["contact"], model, limit, where) if "contact" in data else None
    library = read_library(data["library"], model, limit, contact, where) if "library" in data else None
    encoder = read_encoder(data["encoder"], model, legs, where) if "encoder" in data else None
    simulation = read_simulation(data.get("simulation", {}), model, lqr, Q, where)
    estimator = read_estimator(data.get("estimator", {}), model, where, encoder, "library" in data)
    schedule = read_schedule(data["schedule"], model, params, estimator, where) if "schedule" in data else None
    if schedule is not None:  # the table's values stay distinct in the header's scalar
        held = np.array(schedule.values, dtype=np.float32 if fw["scalar"] == "float" else np.float64)
        if not np.all(np.diff(held) > 0):
            raise InputError(f"{where}: 'schedule.values' are not distinct in the {fw['scalar']} header "
                             f"(as {fw['scalar']}: {', '.join(f'{float(v):.9g}' for v in held)}); space them further")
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
                  allow_unstable=bool(allow_unstable), contact=contact, library=library)


def model_name_in(text: str, where: str) -> str | None:
    name = parse_toml(text, where).get("model")
    if name is not None and not isinstance(name, str):
        raise InputError(f"{where}: 'model' must be a string")
    return name


def load_for(config_path: str | None, model_file: str | None) -> tuple[Model, Config]:
    """Resolve the model and config from CLI arguments (defaults: built-in minitaur)."""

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
    return load(models.get(name), builtin_text(name), f"built-in {name} config")


def builtin_text(name: str) -> str:
    """The built-in config's TOML text (generated for the cart_pendulum_N family)."""
    m = models.FAMILY.fullmatch(name)
    if m and models.is_builtin(name):
        return models.cart_pendulum.config_text(int(m.group(1)))
    path = builtin_path(name)
    if not path.is_file():
        raise InputError(f"model {name} has no built-in config")
    return path.read_text(encoding="utf-8")
