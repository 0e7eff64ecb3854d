"""A simulation program: the controller's header (the flashed controller_step), the plant's
header and the C loop (templates/sim.c.j2), compiled and loaded."""
from __future__ import annotations

import ctypes
import dataclasses
import math
from dataclasses import dataclass

import jinja2
import numpy as np

from modelgen.about import TEMPLATES, __version__
from modelgen.codegen import c_header
from modelgen.config import Estimator, state_value
from modelgen.design.controller import design_controller, plant_design
from modelgen.errors import InputError
from modelgen.cache import load_library
from modelgen.design.certificate import certificate
from modelgen.sim.settings import METRICS, SimSettings, controller_config, plant_values, warmup_time
from modelgen.symbolic.linearization import equilibrium_values

PLANT_PREFIX = "mg_plant"


def settings_layout(nq: int, nu: int):
    names = ["dt", "steps", "substeps", "settle_steps", "encoder_lsb", "encoder_noise_counts", "imu_noise",
             "imu_bias", "imu_drift", "velocity_filter_tau", "motor_limit", "mu", "strict_contact", "open_loop",
             "v_c", "imu_tau", "gyro_noise", "gyro_bias", "idealised", "warmup_ticks", "header_encoder", "setpoint", "freeze_start", "freeze_ticks",
             "reset_after_freeze"]
    layout = [(n, i) for i, n in enumerate(names)]
    nx = 2 * nq
    k = len(names)
    # arrays: name, length
    for name, size in (("tol_q", nq), ("fall_q", nq), ("x_ss", nx), ("v_p", nx * nx)):
        layout.append((name, k))
        k += size
    return layout, k


def _metrics_layout(nx: int):
    layout = [(n, i) for i, n in enumerate(METRICS)]
    layout.append(("final_error", len(METRICS)))
    return layout, len(METRICS) + nx


# Runs per batch of the batched kernel: 8 doubles fill two AVX or four SSE2 registers per state.
LANES = 8


@dataclass(frozen=True)
class SimProgram:
    """Everything needed to run simulations: C sources and the numeric settings vector.
    Picklable, so any executor (processes, Dask) can run it; workers compile on demand."""
    sources: tuple            # ((filename, text), ...)
    settings: tuple           # the double vector passed to mg_simulate
    nx: int
    nu: int
    steps: int
    n_metrics: int
    metric_names: tuple
    trace_names: tuple
    dt: float
    spectral_radius: float = float("nan")  # of the sampled closed loop (certificate); >= 1: unstable
    slowest_time_constant: float = float("nan")  # s: 1 / min |Re eig| of the design's continuous closed loop

    def run(self, x0: np.ndarray, seeds: np.ndarray, trace: bool = False, batched: bool = True):
        """Outcomes, metrics (and traces) of the runs from x0 with their seeds. ``batched``: the
        lane-batched kernel (mg_simulate_batched, the plant vectorised across LANES runs), else
        one run after another (mg_simulate); the two give bit-identical results."""
        lib = load_library(dict(self.sources))
        x0 = np.ascontiguousarray(x0, dtype=np.float64).reshape(-1, self.nx)
        n = x0.shape[0]
        seeds = np.ascontiguousarray(seeds, dtype=np.uint64).reshape(n)
        s = np.ascontiguousarray(self.settings, dtype=np.float64)
        outcome = np.zeros(n, dtype=np.int32)
        metrics = np.zeros((n, self.n_metrics))
        tr = np.zeros((n, self.steps, len(self.trace_names))) if trace else None
        dp = ctypes.POINTER(ctypes.c_double)
        fn = lib.mg_simulate_batched if batched else lib.mg_simulate
        fn(ctypes.c_int(n), x0.ctypes.data_as(dp), seeds.ctypes.data_as(ctypes.POINTER(ctypes.c_uint64)),
                        s.ctypes.data_as(dp), outcome.ctypes.data_as(ctypes.POINTER(ctypes.c_int32)),
                        metrics.ctypes.data_as(dp), tr.ctypes.data_as(dp) if trace else None)
        return outcome, metrics, tr


def program(model, ctrl_config, plant_parameters: dict | None = None, settings: SimSettings = SimSettings(),
            controller_gains: str | None = None, plant_model=None) -> SimProgram:
    """The simulation of ``model`` under the controller built from ``ctrl_config``, with the
    plant's true parameters ``plant_parameters`` (default: the nominal ones).
    ``controller_gains``: None (as the config says) or "reduced" (derivative gains capped).
    ``plant_model``: the plant, when it is another model than the controller's (same
    coordinates and inputs; e.g. minitaur_legs under a design for minitaur); parameters it
    has and ``model`` lacks come from ``plant_parameters``."""
    settings.sensors.check()
    cfg = controller_config(ctrl_config, settings.sensors)
    if controller_gains == "reduced":
        if cfg.derivative_gain_cap is None:
            raise InputError(f"{cfg.source}: reduced gains need 'lqr.derivative_gain_cap'")
        # the paper's reduced gains give an unstable loop: built to be simulated, as the paper does
        cfg = dataclasses.replace(cfg, apply_cap=True, allow_unstable=True)
    design = design_controller(model, cfg)
    ctrl_header, _ = c_header(design)
    plant = plant_model or model
    if plant is not model and ([s.name for s in plant.states] != [s.name for s in model.states]
                               or [u.name for u in plant.inputs] != [u.name for u in model.inputs]):
        raise InputError(f"plant model {plant.name} and controller model {model.name} differ in states or inputs")
    true = plant_values(model, plant, cfg.parameters, plant_parameters)
    plant_cfg = dataclasses.replace(cfg, scalar="double", prefix=PLANT_PREFIX, parameters=true, apply_cap=False, schedule=None,
                                    estimator=Estimator(),
                                    u_min=np.full(len(model.inputs), -1e300), u_max=np.full(len(model.inputs), 1e300))
    # The plant header needs no gains; its equilibrium is the nominal one (what "converged" means).
    plant_header, _ = c_header(plant_design(plant, plant_cfg, design.x_eq, design.u_eq), lanes=LANES)
    nq, nu = len(model.coordinates), len(model.inputs)
    nx = 2 * nq
    s_layout, n_settings = settings_layout(nq, nu)
    m_layout, n_metrics = _metrics_layout(nx)
    leg = bool(model.extras.get("leg"))
    grf = model.com is not None and model.total_mass is not None
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)), undefined=jinja2.StrictUndefined,
                             trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True)
    trace_names = tuple([s.name for s in model.states] + [u.name for u in model.inputs] + ["grf_x", "grf_y"]
                        + [f"{s.name}_est" for s in model.states])
    sim_c = env.get_template("sim.c.j2").render(
        version=__version__, plant=PLANT_PREFIX, ctrl=cfg.prefix, ctrl_scalar=cfg.scalar, nx=nx, nq=nq, nu=nu,
        settings=s_layout, metrics=m_layout, n_metrics=n_metrics, n_trace=len(trace_names), leg=leg, grf=grf,
        lanes=LANES, gyro=leg and cfg.estimator.kind != "differences",
        rest=design.library_seed is not None and design.library_seed.rest_ticks > 0, encoder=leg and cfg.encoder is not None,
        legs=cfg.legs or 1, counts_per_rev=cfg.encoder.counts_per_rev if cfg.encoder is not None else 0,
        schedule=cfg.schedule.parameter if cfg.schedule is not None else None)
    tol_q, fall_q = settings.criteria(model, cfg)
    dt = cfg.dt
    steps = int(round(settings.t_final / dt))
    sen = settings.sensors
    lsb = 2 * np.pi / 2**sen.encoder_bits if sen.encoder_bits else 0.0
    noise_counts = (2 ** (sen.encoder_bits - sen.encoder_useful_bits)) // 2 if sen.encoder_bits else 0
    values = dict(dt=dt, steps=steps, substeps=settings.substeps, settle_steps=int(round(settings.settle_time / dt)),
                  encoder_lsb=lsb, encoder_noise_counts=noise_counts, imu_noise=sen.imu_noise_rms, imu_tau=sen.imu_tau,
                  imu_bias=sen.imu_bias, imu_drift=sen.imu_drift,
                  # per-sample white noise of the gyro at the loop rate: density * sqrt(rate)
                  gyro_noise=sen.gyro_noise_density / np.sqrt(dt) if sen.gyro_noise_density >= 0 else -1.0,
                  gyro_bias=sen.gyro_bias, idealised=1.0 if sen.idealised else 0.0,
                  velocity_filter_tau=(-1.0 if sen.velocity_filter_tau is None else sen.velocity_filter_tau),
                  header_encoder=1.0 if (cfg.encoder is not None and sen.encoder_bits
                                         and 2 ** sen.encoder_bits == cfg.encoder.counts_per_rev) else 0.0,
                  setpoint=float("nan") if settings.setpoint is None else float(settings.setpoint),
                  freeze_start=-1.0 if settings.freeze is None else float(settings.freeze[0]),
                  freeze_ticks=0 if settings.freeze is None else int(round(settings.freeze[1] / dt)),
                  reset_after_freeze=1.0 if settings.reset_after_freeze else 0.0,
                  warmup_ticks=0 if sen.idealised else int(round(
                      (warmup_time(cfg, design) if settings.warmup is None else settings.warmup) / dt)),
                  motor_limit=cfg.motor_torque_limit or 0.0, mu=settings.mu,
                  strict_contact=1.0 if settings.strict_contact else 0.0,
                  open_loop=1.0 if settings.open_loop else 0.0)
    cert = certificate(plant, design, true)
    values["v_c"] = -1.0 if settings.open_loop else cert.level
    arrays = {"tol_q": tol_q, "fall_q": fall_q, "x_ss": cert.x_ss, "v_p": cert.P.ravel()}
    vec = np.zeros(n_settings)
    for name, idx in s_layout:
        if name in arrays:
            a = np.ravel(arrays[name])
            vec[idx: idx + len(a)] = a
        elif name in values:
            vec[idx] = values[name]
    sources = ((f"{PLANT_PREFIX}.h", plant_header), (f"{cfg.prefix}.h", ctrl_header), ("sim.c", sim_c))
    slow = float(np.min(np.abs(np.real(design.lqr.eig)))) if design.lqr is not None else 0.0
    return SimProgram(sources, tuple(float(v) for v in vec), nx, nu, steps, n_metrics,
                      tuple(METRICS) + tuple(f"final_error_{s.name}" for s in model.states), trace_names, dt,
                      cert.spectral_radius, 1.0 / slow if slow > 0 else float("inf"))


def initial_state(model, config, offsets: dict | None = None, aliases: dict | None = None) -> np.ndarray:
    """Equilibrium + the config's simulation.x0 + ``offsets`` by state name (a number in SI, or
    "5 deg" for an angle; a value may come as (value, where) for error messages) + the stance
    aliases {"gamma0": deg, "phi0": deg, "l0": m} (refused for a model without the stance leg).
    The leg length must start inside the leg's reach."""

    x_eq, _ = equilibrium_values(model, config.parameters)
    offset = np.array(config.simulation.x0, float)
    states = [s.name for s in model.states]
    given = {}
    for name, value in (offsets or {}).items():
        value, where = value if isinstance(value, tuple) else (value, f"initial state {name!r}")
        given[name] = state_value(model, name, value, where, offset=True)
    stance = {"gamma0": (model.extras.get("leg_angle"), "deg"), "phi0": (model.extras.get("pitch"), "deg"),
              "l0": (model.extras.get("leg_length"), "m")}
    for flag, value in (aliases or {}).items():
        if value is None:
            continue
        name, unit = stance[flag]
        if name is None:
            raise InputError(f"--{flag.replace('_', '-')} is for the stance models; model {model.name} has states "
                             f"{', '.join(states)}: use --x0 NAME=VALUE")
        if not math.isfinite(value):
            raise InputError(f"--{flag} must be finite, got {value!r}")
        if name in given:
            raise InputError(f"--{flag} and --x0 {name}=... both set {name}")
        given[name] = state_value(model, name, f"{value!r} deg" if unit == "deg" else value, f"--{flag}",
                                  offset=True)
    for name, v in given.items():
        offset[states.index(name)] = v
    x0 = x_eq + offset
    leg = model.extras.get("leg")
    if leg:
        L1, L2 = (config.parameters[k] for k in leg)
        l0 = x0[[q.name for q in model.coordinates].index(model.extras["leg_length"])]
        if not L2 - L1 < l0 < L1 + L2:
            raise InputError(f"initial leg length {l0:g} m is outside the leg's reach ({L2 - L1:g}, {L1 + L2:g}) m")
    return x0
