"""What a simulation run is told: the outcomes and metrics it reports, its settings (horizon,
criteria, sensors, warm-up) and the true plant's parameters."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from modelgen.config import NUMBER_RANGE, Estimator
from modelgen.errors import InputError
from modelgen.spec import Sensors

OUTCOMES = ("converged", "fell", "lifted_off", "not_converged", "slipped", "holds")


METRICS = ("t_end", "liftoff_time", "slip_time", "saturation_time", "saturated_steps", "min_normal_force",
           "decided_time")




def controller_config(cfg, sensors: Sensors):
    """``cfg`` with the [estimator] these sensors are read through, so that the simulated
    firmware runs it from the header: the Kalman filter (kalman_process_noise) or the
    complementary pitch filter (pitch_filter_tau > 0) with the sensors' gyro."""
    tau = sensors.velocity_filter_tau
    if not sensors.idealised and tau is not None and tau != cfg.velocity_filter_tau:
        cfg = dataclasses.replace(cfg, velocity_filter_tau=float(tau))  # the header's filter is the sensors' tau
    if sensors.idealised:
        return cfg
    if sensors.kalman_process_noise is not None:
        if sensors.gyro_noise_density < 0:
            raise InputError("sensors: the header's Kalman filter reads the gyro: it needs gyro_noise_density >= 0")
        kw = dict(kind="kalman", process_noise=tuple(float(v) for v in sensors.kalman_process_noise),
                  pitch_filter_tau=0.0)
    elif sensors.pitch_filter_tau > 0:
        kw = dict(kind="gyro", process_noise=None, pitch_filter_tau=float(sensors.pitch_filter_tau))
    else:
        return cfg
    # the filter's noise model stays the config's (what the firmware assumes, not the simulated truth)
    base = cfg.estimator if cfg.estimator.kind == kw["kind"] else Estimator()
    est = dataclasses.replace(base, gyro_noise_density=float(sensors.gyro_noise_density),
                              gyro_bias=float(sensors.gyro_bias), **kw)
    return cfg if cfg.estimator == est else dataclasses.replace(cfg, estimator=est)


@dataclass(frozen=True)
class SimSettings:
    """How runs are simulated and judged. tol_q, fall_q and settle_time left at None come
    from the config's [simulation] table (and its defaults, see config.Simulation)."""
    t_final: float = 2.0
    substeps: int = 2                  # RK4 steps per control period
    sensors: Sensors = field(default_factory=Sensors)
    mu: float = 0.8                    # friction coefficient for the slip check
    strict_contact: bool = False       # liftoff makes the outcome "lifted_off", slip (|GRF_x| > mu GRF_y) "slipped"
    tol_q: tuple | None = None         # holds: |q - q_eq| per coordinate over the settle window
    settle_time: float = 0.25
    fall_q: tuple | None = None        # fell: |q - q_eq| beyond this
    open_loop: bool = False            # u = 0: the plant's free response (no controller)
    # s the robot is held at x0 while the controller step runs before the release (None: WARMUP_TIME_CONSTANTS
    # of the header's estimator, at most WARMUP_MAX)
    warmup: float | None = None
    # a schedule's setpoint the firmware requests at the release (<prefix>_set_<parameter>; None: none)
    setpoint: float | None = None
    # (start, duration) s: every reading frozen at its value from the start (a stalled sensor bus);
    # reset_after_freeze: the driver calls <prefix>_estimator_reset() when they move again
    freeze: tuple | None = None
    reset_after_freeze: bool = False

    @classmethod
    def from_config(cls, cfg, **overrides) -> "SimSettings":
        """Settings with the config's [simulation] horizon and settle window (overrides win)."""
        sim = cfg.simulation
        base = {}
        if sim is not None and sim.t_final is not None:
            base["t_final"] = sim.t_final
        if sim is not None and sim.settle_time is not None:
            base["settle_time"] = sim.settle_time
        if sim is not None and isinstance(sim.substeps, int):
            base["substeps"] = sim.substeps
        return cls(**{**base, **{k: v for k, v in overrides.items() if v is not None}})

    def criteria(self, model, cfg):
        """(tol_q, fall_q): these settings' or else the config's [simulation] values."""
        n = len(model.coordinates)
        sim = cfg.simulation
        tol_q = self.tol_q or (sim.tol_q if sim else None)
        fall_q = self.fall_q or (sim.fall_q if sim else None)
        for name, v in (("tol_q", tol_q), ("fall_q", fall_q)):
            if v is None or len(v) != n or any(not (x > 0) for x in v):
                raise InputError(f"simulation: {name} needs {n} positive values")
        if any(t >= f for t, f in zip(tol_q, fall_q)):
            raise InputError("simulation: impossible tolerances: tol_q must be below fall_q")
        if not self.t_final > self.settle_time > 0:
            raise InputError("simulation: need t_final > settle_time > 0")
        if self.setpoint is not None and (cfg.schedule is None or not (
                cfg.schedule.values[0] <= self.setpoint <= cfg.schedule.values[-1])):
            raise InputError("simulation: a setpoint needs a config with a [schedule] and a value inside its table"
                             + (f" [{cfg.schedule.values[0]:g}, {cfg.schedule.values[-1]:g}]" if cfg.schedule else ""))
        if self.freeze is not None and not (len(self.freeze) == 2 and 0 <= self.freeze[0] < self.t_final
                                            and 0 < self.freeze[1] <= self.t_final):
            raise InputError("simulation: a sensor freeze is (start, duration) s with 0 <= start < t_final and "
                             "0 < duration <= t_final")
        if self.freeze is not None and self.sensors.idealised:
            raise InputError("simulation: a sensor freeze acts on the controller step's readings, not the idealised loop")
        if self.warmup is not None and not 0 <= self.warmup <= 60:
            raise InputError(f"simulation: the warm-up must be in [0, 60] s, got {self.warmup!r}")
        if self.t_final / cfg.dt > 1e8:
            raise InputError(f"simulation: t_final {self.t_final:g} s is {self.t_final / cfg.dt:.3g} control periods "
                             "(at most 1e8)")
        return tuple(tol_q), tuple(fall_q)


WARMUP_TIME_CONSTANTS = 5.0   # default warm-up: this many of the estimator's slowest time constant


WARMUP_MAX = 5.0              # s


def warmup_time(cfg, design=None) -> float:
    """The default warm-up of ``cfg``'s controller step: WARMUP_TIME_CONSTANTS of its estimator's
    slowest time constant (the rate filter's tau; the complementary filter's), at most
    WARMUP_MAX s; for the Kalman filter (reset at the release) none, or with a library's rest
    seed (``design``'s library_seed.rest_ticks) its transient's length (the rest as long as the
    filter's own gains take to settle), at most WARMUP_MAX s but never shorter than the rest
    the header needs to seed from (rest_ticks): the robot held that long is fed to estimator_rest."""
    est = cfg.estimator
    if est.kind == "kalman":
        # held, the filter predicts motion from its commands that the hands prevent: its driver
        # resets it at the release (README), which is where the run starts; a header with the rest
        # seed is fed its readings at rest instead (estimator_rest)
        seed = getattr(design, "library_seed", None)
        if seed is None or seed.rest_ticks == 0:
            return 0.0
        return float(max(seed.rest_ticks * cfg.dt, min(WARMUP_MAX, int(design.kalman.L_ticks[-1]) * cfg.dt)))
    T = cfg.velocity_filter_tau
    if est.kind == "gyro":
        T = max(T, est.pitch_filter_tau)
    return float(min(WARMUP_MAX, WARMUP_TIME_CONSTANTS * T))


def plant_values(model, plant, nominal: dict, overrides: dict | None) -> dict:
    """The plant's true parameters in its own order: the controller's nominal values with
    ``overrides``; a parameter only the plant has must be among the overrides."""
    names = [p.name for p in plant.parameters]
    for k in overrides or {}:
        if k not in names:
            raise InputError(f"plant parameter {k!r} is not a parameter of {plant.name}")
    missing = [k for k in names if k not in nominal and k not in (overrides or {})]
    if missing:
        raise InputError(f"plant {plant.name}: no value for parameter {missing[0]!r} (not in {model.name}'s config)")
    merged = {**nominal, **{k: float(v) for k, v in (overrides or {}).items()}}
    for p in plant.parameters:
        v = merged.get(p.name)
        if v is not None and not np.isfinite(v):
            raise InputError(f"plant parameter {p.name} = {v!r} is not finite")
        if v is not None and v != 0 and not NUMBER_RANGE[0] <= abs(v) <= NUMBER_RANGE[1]:
            raise InputError(f"plant parameter {p.name} = {v:g}: |value| must be 0 or in [{NUMBER_RANGE[0]:g}, "
                             f"{NUMBER_RANGE[1]:g}] (beyond, the plant header's constants overflow double)")
        if v is not None and p.symbol.is_positive and not v > 0:
            raise InputError(f"plant parameter {p.name} = {v:g} is not physical: {p.description} must be positive")
        if v is not None and p.symbol.is_nonnegative and not v >= 0:
            raise InputError(f"plant parameter {p.name} = {v:g} is not physical: {p.description} must be >= 0")
    return {k: float(merged[k]) for k in names}
