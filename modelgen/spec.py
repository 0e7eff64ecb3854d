"""The sensors' error models and their sourced defaults (../shared/spec/minitaur.md, paper 3.1.3).

Below every layer that reads them: config takes the gyro's defaults for [estimator], design
the noise the rate estimates see, sim the readings it synthesises.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from modelgen.errors import InputError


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


def paper_sensors(useful_bits: int = 9) -> Sensors:
    """Paper 3.1.3: 12-bit AS5145B with 2-3 noisy LSBs (9 useful bits), IMU pitch error RMS
    0.0723 rad; velocities from filtered differences."""
    return Sensors(encoder_bits=12, encoder_useful_bits=useful_bits, imu_noise_rms=0.0723,
                   velocity_filter_tau=0.01)
