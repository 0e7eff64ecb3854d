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

# the package's names, from the module that defines each
from modelgen.cache import (COMPILE_FLAGS, NATIVE_FLAGS, cache_dir, compile_flags, compile_sources,  # noqa: F401
                            compiler_identity, host_cpu, load_library)
from modelgen.design.certificate import CONVERGED_LEVEL, Certificate, certificate  # noqa: F401
from modelgen.sim.program import LANES, PLANT_PREFIX, SimProgram, initial_state, program, settings_layout  # noqa: F401
from modelgen.sim.runs import (HORIZON_RANGE, HORIZON_TIME_CONSTANTS, SUBSTEP_CHOICES, SUBSTEP_TOL,  # noqa: F401
                               Trajectory, auto_horizon, choose_substeps, run_many, simulate, with_horizon,
                               with_substeps)
from modelgen.sim.settings import (METRICS, OUTCOMES, WARMUP_MAX, WARMUP_TIME_CONSTANTS,  # noqa: F401
                                   SimSettings, controller_config, plant_values, warmup_time)
from modelgen.spec import (GYRO_BIAS, GYRO_NOISE_DENSITY, Sensors, estimator_sensors, gyro_sensors,  # noqa: F401
                           paper_sensors)
