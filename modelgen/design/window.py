"""The controller step's plausibility checks on its readings, each one function used by the
header (codegen) and the step's Python reference alike: the window ([safety] window), the band a
reading must lie in before anything reads it; the rate gate's noise allowance ([safety]
gate_sigmas), what the sensors' own noise moves a reading between two ticks."""
from __future__ import annotations

import numpy as np

from modelgen.config import measured_inputs
from modelgen.design.estimator import encoder_noise_std, noise_sensors
from modelgen.symbolic.kinematics import FiveBarLeg


def gate_noise(model, config, safety) -> np.ndarray | None:
    """Per measured input, what the rate gate allows beyond max_rate * dt: gate_sigmas standard
    deviations of the difference of two readings, sqrt(2) times a reading's noise as the config's
    [estimator] states it (each motor angle: the encoders' counts and useful bits; the pitch: the
    IMU's error RMS; other coordinates: none stated, none allowed). None: no gate."""
    if safety.max_rate is None:
        return None
    meas = len(safety.max_rate)
    if not (model.extras.get("leg") and safety.gate_sigmas > 0):
        return np.zeros(meas)
    sensors = noise_sensors(config)
    names = measured_inputs(model)
    sigma = np.array([encoder_noise_std(sensors) if k < 2 else
                      sensors.imu_noise_rms if name == model.extras["pitch"] else 0.0
                      for k, name in enumerate(names)])
    return safety.gate_sigmas * np.sqrt(2.0) * sigma


def window_bounds(model, config, x_eq, safety):
    """(lo, hi) of the plausibility window per measured input, or None: the safety.window
    half-widths about the inputs' upright values (the motor angles of the equilibrium stance)."""
    if safety.window is None:
        return None
    n = len(model.coordinates)
    if model.extras.get("leg"):
        leg = FiveBarLeg(*(config.parameters[k] for k in model.extras["leg"]))
        th = np.ravel(leg.inverse_numeric(x_eq[0], x_eq[1], x_eq[2]))
        center = np.r_[th, np.asarray(x_eq[2:n], float)]
    else:
        center = np.asarray(x_eq[:n], float)
    return center - safety.window, center + safety.window
