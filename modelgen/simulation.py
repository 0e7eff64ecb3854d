"""Closed-loop simulation: the generated firmware controller in the loop.

The controller is the generated C header itself (float by default), compiled together
with a double-precision header of the plant (the same model with the true, possibly
perturbed, parameters) and a small C loop (templates/sim.c.j2) into a shared library
called through ctypes. Per control period the loop synthesises the raw readings from the
true state (motor angles through the true 5-bar and the encoders: quantised, noisy, through
the header's own encoder_angle; the IMU pitch with its error model; the rate gyro with its
noise and bias) and calls the firmware's entry point, ``<prefix>_controller_step``: its gate,
hold, safe output, estimator, law, clamp and slew limit are the flashed ones. Its motor
torques act through the true 5-bar; then the ground reaction force, and RK4 substeps of the
plant under the held input. Before the release the robot is held at x0 while the step runs
(the warm-up), so that its estimator starts where the firmware's would.

``Sensors(idealised=True)`` instead runs the paper's idealised loop (the law on the sensed
coordinates and true or differenced rates, no gate, hold or estimator): for the paper's
idealised cases only, never a design comparison.
"""
from __future__ import annotations

import ctypes
import dataclasses
import functools
import hashlib
import os
import subprocess
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import jinja2
import numpy as np

from modelgen import TEMPLATES, __version__
from modelgen.errors import InputError

OUTCOMES = ("converged", "fell", "lifted_off", "not_converged", "slipped", "holds")
METRICS = ("t_end", "liftoff_time", "slip_time", "saturation_time", "saturated_steps", "min_normal_force",
           "decided_time")
CONVERGED_LEVEL = 0.25  # converged: V <= this fraction of the largest unsaturated LQR level, for settle_time
PLANT_PREFIX = "mg_plant"


@dataclass(frozen=True)
class Sensors:
    """Sensor models. Defaults are ideal; the paper's figures are in `paper_sensors()`."""
    encoder_bits: int = 0             # 0: ideal encoders
    encoder_useful_bits: int = 0      # lowest (bits - useful) counts are noisy
    imu_noise_rms: float = 0.0        # rad RMS of the IMU pitch error
    imu_tau: float = 0.0              # s: 0 white noise at the loop rate; > 0 a Gauss-Markov error (first-
                                      # order filtered noise, correlation time imu_tau), like a filtered estimate
    imu_bias: float = 0.0             # rad
    imu_drift: float = 0.0            # rad/s
    # s: the header's rate filter (None: the config's firmware.velocity_filter_tau); with
    # ``idealised``, < 0 (or None) means true rates
    velocity_filter_tau: float | None = None
    # a rate gyro on the body (stance models): its white noise density (rad/s/sqrt(Hz); < 0: no
    # gyro) and bias (rad/s). pitch_filter_tau > 0 builds the header with the gyro kind: the pitch a
    # complementary filter of gyro and IMU pitch (b = tau / (tau + dt): the IMU error low-passed, the
    # gyro's bias an offset tau * bias), the rates filtered differences (the header's comment)
    gyro_noise_density: float = -1.0
    gyro_bias: float = 0.0
    pitch_filter_tau: float = 0.0
    # a steady-state Kalman filter instead (stance models; design.estimator): white accelerations
    # (one per coordinate) as its process noise; it fuses the encoders, the IMU pitch and the gyro
    kalman_process_noise: tuple | None = None
    # the paper's idealised loop instead of the controller step (no gate, hold, estimator)
    idealised: bool = False

    def check(self):
        if self.encoder_bits < 0 or not (0 <= self.encoder_useful_bits <= self.encoder_bits):
            raise InputError("sensors: need 0 <= encoder_useful_bits <= encoder_bits")
        if self.imu_noise_rms < 0:
            raise InputError("sensors: imu_noise_rms must be >= 0")
        if not self.imu_tau >= 0:
            raise InputError("sensors: imu_tau must be >= 0")
        if not (self.pitch_filter_tau >= 0 and np.isfinite(self.gyro_bias) and np.isfinite(self.gyro_noise_density)):
            raise InputError("sensors: need pitch_filter_tau >= 0 and finite gyro noise and bias")
        if self.pitch_filter_tau > 0 and self.gyro_noise_density < 0:
            raise InputError("sensors: pitch_filter_tau fuses the gyro: it needs gyro_noise_density >= 0")
        if self.kalman_process_noise is not None and self.pitch_filter_tau > 0:
            raise InputError("sensors: the Kalman filter fuses the IMU pitch itself: pitch_filter_tau must be 0")
        if self.idealised and (self.kalman_process_noise is not None or self.pitch_filter_tau > 0):
            raise InputError("sensors: the idealised loop has no estimator: the gyro filter and the Kalman filter run "
                             "in the controller step only")
        if not self.idealised and self.velocity_filter_tau is not None and not self.velocity_filter_tau >= 0:
            raise InputError("sensors: true rates (velocity_filter_tau < 0) exist in the idealised loop only: the "
                             "controller step estimates them")


# MPU-6000 rate gyro, minitaur.md: 0.005 deg/s/sqrt(Hz); the bias after a standstill calibration at
# start-up is our assumption (the +-20 deg/s zero-rate offset is the uncalibrated spread)
GYRO_NOISE_DENSITY = np.radians(0.005)   # rad/s/sqrt(Hz)
GYRO_BIAS = np.radians(0.1)              # rad/s


def gyro_sensors(base: "Sensors", pitch_filter_tau: float = 1.0, noise_density: float = GYRO_NOISE_DENSITY,
                 bias: float = GYRO_BIAS) -> "Sensors":
    """``base`` with the pitch rate from the gyro and the pitch from a complementary filter."""
    import dataclasses
    return dataclasses.replace(base, gyro_noise_density=noise_density, gyro_bias=bias,
                               pitch_filter_tau=pitch_filter_tau)


def estimator_sensors(base: Sensors, est) -> Sensors:
    """The hardware ``base`` read through a config's [estimator] (config.Estimator): the gyro's
    noise and bias from the estimator table, the complementary filter or the Kalman filter."""
    if est.kind == "differences":
        return base
    if est.kind == "gyro":
        return gyro_sensors(base, est.pitch_filter_tau, est.gyro_noise_density, est.gyro_bias)
    return dataclasses.replace(gyro_sensors(base, 0.0, est.gyro_noise_density, est.gyro_bias),
                               kalman_process_noise=tuple(est.process_noise))


def controller_config(cfg, sensors: Sensors):
    """``cfg`` with the [estimator] these sensors are read through, so that the simulated
    firmware runs it from the header: the Kalman filter (kalman_process_noise) or the
    complementary pitch filter (pitch_filter_tau > 0) with the sensors' gyro."""
    from modelgen.config import Estimator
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


def paper_sensors(useful_bits: int = 9) -> Sensors:
    """Paper 3.1.3: 12-bit AS5145B with 2-3 noisy LSBs (9 useful bits), IMU pitch error RMS
    0.0723 rad; velocities from filtered differences."""
    return Sensors(encoder_bits=12, encoder_useful_bits=useful_bits, imu_noise_rms=0.0723,
                   velocity_filter_tau=0.01)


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


def warmup_time(cfg, report) -> float:
    """The default warm-up of ``cfg``'s controller step: WARMUP_TIME_CONSTANTS of its estimator's
    slowest time constant (the rate filter's tau; the complementary filter's), at most
    WARMUP_MAX s; none for the Kalman filter (reset at the release)."""
    est = cfg.estimator
    if est.kind == "kalman":
        # held, the filter predicts motion from its commands that the hands prevent: its driver
        # resets it at the release (README), which is where the run starts
        return 0.0
    T = cfg.velocity_filter_tau
    if est.kind == "gyro":
        T = max(T, est.pitch_filter_tau)
    return float(min(WARMUP_MAX, WARMUP_TIME_CONSTANTS * T))


def _settings_layout(nq: int, nu: int):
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


@dataclass(frozen=True)
class Certificate:
    """Where a run counts as converged: V(x) = (x - x_ss)' P (x - x_ss) <= level, with x_ss the
    closed loop's equilibrium on the true plant, P the Lyapunov matrix of its sampled
    linearization (A_cl' P A_cl - P = -(Q + K' R K)) and level = CONVERGED_LEVEL times the
    largest level on which the linear law stays inside the input and motor limits. level < 0:
    the sampled loop is linearly unstable (or x_ss not found): no run can converge."""
    x_ss: np.ndarray
    P: np.ndarray
    level: float
    spectral_radius: float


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
        if v is not None and p.symbol.is_positive and not v > 0:
            raise InputError(f"plant parameter {p.name} = {v:g} is not physical: {p.description} must be positive")
        if v is not None and p.symbol.is_nonnegative and not v >= 0:
            raise InputError(f"plant parameter {p.name} = {v:g} is not physical: {p.description} must be >= 0")
    return {k: float(merged[k]) for k in names}


def certificate(model, cfg, report, true: dict) -> Certificate:
    """``model``: the plant (its parameters ``true``); ``cfg`` and ``report``: the controller's."""
    from scipy.linalg import solve_discrete_lyapunov
    from scipy.optimize import fsolve

    from modelgen import lqr
    from modelgen.numerics import casadi_model

    rg = report.get("reduced_gains") or {}
    key = "K_discrete" if cfg.gains == "discrete" else "K"
    K = np.array(rg[key] if cfg.apply_cap else report[key])
    x_eq, u_eq = (np.array(report["equilibrium"][k]) for k in ("x_eq", "u_eq"))
    n, nx = len(model.coordinates), len(x_eq)
    cm = casadi_model(model)
    p = [true[k] for k in cm.parameter_names]
    f = lambda x, u: np.array(cm.forward_dynamics(x, u, p)).ravel()
    leg = model.extras.get("leg")
    if leg:
        # What the firmware sees and delivers: the true motor angles read through the nominal
        # 5-bar, its motor torques through the true 5-bar (a link-length error biases both).
        from modelgen.kinematics import FiveBarLeg
        nominal, real = (FiveBarLeg(*(vals[k] for k in leg)) for vals in (cfg.parameters, true))
        legs = cfg.legs or 1

        def commands(x):
            th = np.ravel(real.inverse_numeric(x[0], x[1], x[2]))
            lm, gm = (float(v) for v in nominal.forward_numeric(th[0], th[1], x[2]))
            u = u_eq - K @ (np.r_[lm, gm, x[2:n], x[n:]] - x_eq)
            mt = np.ravel(nominal.motor_torques_numeric(u[0], u[1], lm, legs=legs))
            return u, mt, np.ravel(real.virtual_inputs_numeric(mt[0], mt[1], x[0])) * legs
    else:
        def commands(x):
            u = u_eq - K @ (x - x_eq)
            return u, np.zeros(0), u
    accel = lambda q: f(np.r_[q, np.zeros(n)], commands(np.r_[q, np.zeros(n)])[2])[n:]
    fail = Certificate(x_eq, np.eye(nx), -1.0, float("nan"))
    try:
        q_ss, _, ier, _ = fsolve(accel, x_eq[:n], full_output=True, xtol=1e-13)
        x_ss = np.r_[q_ss, np.zeros(n)]
        if ier != 1 or not np.all(np.isfinite(x_ss)) or np.max(np.abs(accel(q_ss))) > 1e-8:
            return fail
        u_ss, mt_ss, ua_ss = commands(x_ss)
    except InputError:  # the root solve left the leg's reach
        return fail
    h = 1e-6
    jac = lambda g, m: np.column_stack([(g(x_ss + h * e)[m] - g(x_ss - h * e)[m]) / (2 * h) for e in np.eye(nx)])
    J_u, J_mt, J_app = jac(commands, 0), jac(commands, 1), jac(commands, 2)
    A = np.column_stack([(f(x_ss + h * e, ua_ss) - f(x_ss - h * e, ua_ss)) / (2 * h) for e in np.eye(nx)])
    B = np.column_stack([(f(x_ss, ua_ss + h * e) - f(x_ss, ua_ss - h * e)) / (2 * h) for e in np.eye(len(u_eq))])
    Ad, Bd = lqr.c2d(A, B, cfg.dt)
    A_cl = Ad + Bd @ J_app
    rho = float(np.max(np.abs(np.linalg.eigvals(A_cl))))
    if not rho < 1:
        return Certificate(x_ss, np.eye(nx), -1.0, rho)
    try:
        P = solve_discrete_lyapunov(A_cl.T, cfg.Q + J_app.T @ cfg.R @ J_app)
        P = (P + P.T) / 2
        Pinv = np.linalg.inv(P)
    except (np.linalg.LinAlgError, ValueError):  # a user model's loop with no usable certificate
        return Certificate(x_ss, np.eye(nx), -1.0, rho)
    rows, room = list(J_u), list(np.minimum(cfg.u_max - u_ss, u_ss - cfg.u_min))
    if leg and cfg.motor_torque_limit:
        rows += list(J_mt)
        room += list(cfg.motor_torque_limit - np.abs(mt_ss))
    levels = [r ** 2 / float(k @ Pinv @ k) for k, r in zip(rows, room) if float(k @ Pinv @ k) > 0]
    if not levels or min(room) <= 0:
        return Certificate(x_ss, P, -1.0, rho)
    return Certificate(x_ss, P, CONVERGED_LEVEL * min(levels), rho)


def _metrics_layout(nx: int):
    layout = [(n, i) for i, n in enumerate(METRICS)]
    layout.append(("final_error", len(METRICS)))
    return layout, len(METRICS) + nx


# Runs per batch of the batched kernel: 8 doubles fill two AVX or four SSE2 registers per state.
LANES = 8

# -O3 and the host's vector width for the batched kernel (1.5x on the all-converging map);
# ISO C99 with contraction off keeps every result bit for bit what -O2 without them gives.
COMPILE_FLAGS = ("-std=c99", "-O3", "-ffp-contract=off", "-fPIC", "-shared", "-Wall", "-Wextra", "-Werror")
# -mtune=generic: with -march=native alone, gcc 12 on an AMD EPYC (znver1 tuning) made the batched
# kernel differ from the scalar loop in the last bit of the ground force (every operation is
# IEEE, contraction is off; the cause was not found). Generic tuning keeps the instruction set
# and restores bit-for-bit equality (tests/test_simulation.py checks it on every host).
NATIVE_FLAGS = ("-march=native", "-mtune=generic")


@functools.lru_cache(maxsize=None)
def compile_flags(cc: str) -> tuple:
    """COMPILE_FLAGS, plus -march=native where the compiler accepts it."""
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "probe.c"
        src.write_text("int mg_probe(void) { return 0; }\n")
        r = subprocess.run([cc, *COMPILE_FLAGS, *NATIVE_FLAGS, str(src), "-o", str(Path(tmp) / "probe.so")],
                           capture_output=True, text=True)
    return COMPILE_FLAGS + (NATIVE_FLAGS if r.returncode == 0 else ())


@functools.lru_cache(maxsize=None)
def host_cpu() -> str:
    """What -march=native means here (part of the cache key: a cache shared between machines
    must not hand one CPU's library to another)."""
    import platform
    try:
        info = Path("/proc/cpuinfo").read_text()
        lines = [l for l in info.splitlines() if l.split(":")[0].strip() in ("model name", "flags", "Features",
                                                                              "CPU part")]
        return "\n".join(sorted(set(lines)))
    except OSError:
        return f"{platform.machine()} {platform.processor()}"


def cache_dir() -> Path:
    """The per-user compile cache: $MODELGEN_CACHE, else $XDG_CACHE_HOME/modelgen, else
    ~/.cache/modelgen; created with mode 0700. A directory another user owns, or that group or
    others may write, is refused: a library planted there would run as us."""
    env = os.environ.get("MODELGEN_CACHE")
    if env:
        d = Path(env)
    else:
        base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
        d = Path(base) / "modelgen"
    try:
        d.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = d.lstat()
    except OSError as exc:
        raise InputError(f"compile cache {d}: cannot create it: {exc.strerror}") from None
    import stat
    if not stat.S_ISDIR(st.st_mode):
        raise InputError(f"compile cache {d}: not a directory (a symlink or file is refused)")
    if st.st_uid != os.getuid():
        raise InputError(f"compile cache {d}: owned by uid {st.st_uid}, not by you (uid {os.getuid()}): refused")
    if st.st_mode & 0o022:
        raise InputError(f"compile cache {d}: writable by group or others (mode {stat.S_IMODE(st.st_mode):o}): "
                         "refused; chmod 700 it or remove it")
    return d


@functools.lru_cache(maxsize=None)
def compiler_identity(cc: str = "gcc") -> str:
    """The compiler's resolved path and its --version text: part of every cache key."""
    import shutil
    path = shutil.which(cc)
    if path is None:
        raise InputError(f"simulation needs a C compiler: {cc} not found on PATH")
    r = subprocess.run([path, "--version"], capture_output=True, text=True)
    return f"{os.path.realpath(path)}\n{r.stdout}"


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def compile_sources(sources: dict) -> Path:
    """Compile {filename: text} (sim.c + headers) into a shared library, cached by the sources,
    the compiler (path and version) and the flags. The library's sha256 is recorded beside it
    and checked before every load: a library that does not match is rebuilt, never loaded."""
    ident = compiler_identity()
    flags = compile_flags(ident.split("\n")[0])
    material = "\0".join([ident, host_cpu(), " ".join(flags), *(f"{k}\0{v}" for k, v in sorted(sources.items()))])
    key = hashlib.sha256(material.encode()).hexdigest()[:32]
    d = cache_dir()
    lib, record = d / f"sim_{key}.so", d / f"sim_{key}.sha256"
    try:
        if lib.is_file() and record.is_file() and record.read_text().strip() == _digest(lib):
            return lib
    except OSError:
        pass
    with tempfile.TemporaryDirectory(dir=d) as tmp:
        for name, text in sources.items():
            Path(tmp, name).write_text(text)
        out = Path(tmp) / "sim.so"
        cmd = [ident.split("\n")[0], *flags, "-I", tmp, str(Path(tmp) / "sim.c"), "-o", str(out), "-lm"]
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(f"compiling the simulation failed:\n{r.stderr}")
        digest = _digest(out)
        Path(tmp, "rec").write_text(digest + "\n")
        os.replace(out, lib)  # atomic: concurrent workers may race to the same key
        os.replace(Path(tmp, "rec"), record)
    return lib


def load_library(sources: dict):
    """ctypes handle of the compiled sources (compile_sources verified its content against the
    key's record; the cache is private to this user, so no one else can swap it after)."""
    return ctypes.CDLL(str(compile_sources(sources)))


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
    from modelgen.build import build_outputs

    settings.sensors.check()
    cfg = controller_config(ctrl_config, settings.sensors)
    if controller_gains == "reduced":
        if cfg.derivative_gain_cap is None:
            raise InputError(f"{cfg.source}: reduced gains need 'lqr.derivative_gain_cap'")
        # the paper's reduced gains give an unstable loop: built to be simulated, as the paper does
        cfg = dataclasses.replace(cfg, apply_cap=True, allow_unstable=True)
    files, report = build_outputs(model, cfg)
    ctrl_header = files[f"{cfg.prefix}.h"]
    plant = plant_model or model
    if plant is not model and ([s.name for s in plant.states] != [s.name for s in model.states]
                               or [u.name for u in plant.inputs] != [u.name for u in model.inputs]):
        raise InputError(f"plant model {plant.name} and controller model {model.name} differ in states or inputs")
    true = plant_values(model, plant, cfg.parameters, plant_parameters)
    from modelgen.config import Estimator
    plant_cfg = dataclasses.replace(cfg, scalar="double", prefix=PLANT_PREFIX, parameters=true, apply_cap=False, schedule=None,
                                    estimator=Estimator(),
                                    u_min=np.full(len(model.inputs), -1e300), u_max=np.full(len(model.inputs), 1e300))
    from modelgen.codegen import c_header
    # The plant header needs no gains; its equilibrium is the nominal one (what "converged" means).
    x_eq = report["equilibrium"]["x_eq"]
    plant_header, _ = c_header(plant, plant_cfg, np.zeros((len(model.inputs), len(model.states))),
                               x_eq, report["equilibrium"]["u_eq"], lanes=LANES)
    nq, nu = len(model.coordinates), len(model.inputs)
    nx = 2 * nq
    s_layout, n_settings = _settings_layout(nq, nu)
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
        lanes=LANES, gyro=leg and cfg.estimator.kind != "differences", encoder=leg and cfg.encoder is not None,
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
                      (warmup_time(cfg, report) if settings.warmup is None else settings.warmup) / dt)),
                  motor_limit=cfg.motor_torque_limit or 0.0, mu=settings.mu,
                  strict_contact=1.0 if settings.strict_contact else 0.0,
                  open_loop=1.0 if settings.open_loop else 0.0)
    cert = certificate(plant, cfg, report, true)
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
    return SimProgram(sources, tuple(float(v) for v in vec), nx, nu, steps, n_metrics,
                      tuple(METRICS) + tuple(f"final_error_{s.name}" for s in model.states), trace_names, dt,
                      cert.spectral_radius)


def initial_state(model, config, offsets: dict | None = None, aliases: dict | None = None) -> np.ndarray:
    """Equilibrium + the config's simulation.x0 + ``offsets`` by state name (a number in SI, or
    "5 deg" for an angle; a value may come as (value, where) for error messages) + the stance
    aliases {"gamma0": deg, "phi0": deg, "l0": m} (refused for a model without the stance leg).
    The leg length must start inside the leg's reach."""
    import math

    from modelgen.config import state_value
    from modelgen.linearization import equilibrium_values
    x_eq, _ = equilibrium_values(model, config.parameters)
    offset = np.array(config.simulation.x0, float)
    states = [s.name for s in model.states]
    given = {}
    for name, value in (offsets or {}).items():
        value, where = value if isinstance(value, tuple) else (value, f"initial state {name!r}")
        given[name] = state_value(model, name, value, where)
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
        given[name] = math.radians(value) if unit == "deg" else value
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


@dataclass
class Trajectory:
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    grf: np.ndarray
    x_est: np.ndarray
    outcome: str
    metrics: dict


def simulate(prog: SimProgram, x0, seed: int = 0) -> Trajectory:
    """One trajectory with its time series (cut where it fell)."""
    outcome, metrics, tr = prog.run(np.asarray(x0, float)[None, :], np.array([seed], np.uint64), trace=True)
    m = dict(zip(prog.metric_names, metrics[0]))
    n = int(round(m["t_end"] / prog.dt))
    tr = tr[0, :n]
    nx, nu = prog.nx, prog.nu
    return Trajectory(np.arange(n) * prog.dt, tr[:, :nx], tr[:, nx:nx + nu], tr[:, nx + nu:nx + nu + 2],
                      tr[:, nx + nu + 2:], OUTCOMES[outcome[0]], m)


def _chunk(prog: SimProgram, x0, seeds):
    outcome, metrics, _ = prog.run(x0, seeds)
    return outcome, metrics


def run_many(prog: SimProgram, x0: np.ndarray, seeds: np.ndarray, executor=None, chunk: int = 250,
             progress=None):
    """All trajectories, split into chunks over ``executor`` (any concurrent.futures
    executor; None runs in this process). Results are in input order."""
    x0 = np.asarray(x0, float).reshape(-1, prog.nx)
    seeds = np.asarray(seeds, np.uint64)
    parts = [(i, min(i + chunk, len(x0))) for i in range(0, len(x0), chunk)]
    outcome = np.zeros(len(x0), np.int32)
    metrics = np.zeros((len(x0), prog.n_metrics))
    if executor is None:
        for a, b in parts:
            outcome[a:b], metrics[a:b] = _chunk(prog, x0[a:b], seeds[a:b])
            if progress:
                progress(b - a)
        return outcome, metrics
    futures = {executor.submit(_chunk, prog, x0[a:b], seeds[a:b]): (a, b) for a, b in parts}
    from concurrent.futures import as_completed
    for fut in as_completed(futures):
        a, b = futures[fut]
        outcome[a:b], metrics[a:b] = fut.result()
        if progress:
            progress(b - a)
    return outcome, metrics


SUBSTEP_TOL = 1e-6      # auto substeps: max |x_s - x_2s| over a run, relative to max(1, |x|) per state
SUBSTEP_CHOICES = (1, 2, 4, 8, 16, 32)


def with_substeps(prog: SimProgram, substeps: int) -> SimProgram:
    """The same program with another RK4 substep count (a runtime setting: no recompile)."""
    layout, _ = _settings_layout(prog.nx // 2, prog.nu)
    idx = dict(layout)["substeps"]
    s = list(prog.settings)
    s[idx] = float(substeps)
    return dataclasses.replace(prog, settings=tuple(s))


def choose_substeps(prog: SimProgram, x0, tol: float = SUBSTEP_TOL, seed: int = 0) -> tuple[int, float]:
    """The smallest RK4 substep count s whose run from ``x0`` differs from the run with 2s by at
    most ``tol`` (max over time and states of |x_s - x_2s| / max(1, |x_2s|)): Richardson's
    estimate of the error of s, since RK4's error falls 16x when the step halves. Returns
    (s, estimated error); InputError if even the largest choice misses ``tol``."""
    if not (isinstance(tol, float) and 0 < tol < 1):
        raise InputError(f"substep tolerance must be in (0, 1), got {tol!r}")
    runs = {}

    def traj(s):
        if s not in runs:
            runs[s] = simulate(with_substeps(prog, s), x0, seed).x
        return runs[s]
    for s in SUBSTEP_CHOICES[:-1]:
        a, b = traj(s), traj(2 * s)
        n = min(len(a), len(b))
        if n == 0:
            continue
        err = float(np.max(np.abs(a[:n] - b[:n]) / np.maximum(1.0, np.abs(b[:n]))))
        if len(a) == len(b) and err <= tol:
            return s, err
    raise InputError(f"no RK4 substep count up to {SUBSTEP_CHOICES[-1]} meets the tolerance {tol:g} from this start")
