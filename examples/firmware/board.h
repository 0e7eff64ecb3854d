/* Board interface of the example firmware: what the control tick reads and writes.
 * A real port implements these on the STM32F303 (SPI encoders, IMU EKF, motor PWM). */
#ifndef BOARD_H
#define BOARD_H

#include <stdint.h>

#define BOARD_LEGS 2             /* hind legs: they act in parallel as the virtual leg */
#define BOARD_CONTROL_RATE_HZ 1000u  /* SysTick rate; control.c checks it against the header */

uint16_t board_encoder_count(int leg, int motor);   /* raw count, AS5145B: 12 bits */
float board_imu_pitch(void);                        /* body pitch phi (rad); NaN if the IMU has no fresh sample */
float board_imu_pitch_rate(void);                   /* the gyro's pitch rate phi' (rad/s), bias calibrated at
                                                       standstill; NaN if no fresh sample (read when the
                                                       header's estimator uses the gyro: MINITAUR_HAS_GYRO) */
int board_robot_at_rest(void);                      /* 1 while the robot is held still before its release (a
                                                       stand or a hand, read from a switch): the header's rest
                                                       seed averages these readings (MINITAUR_LIBRARY_REST_TICKS) */
void board_set_motor_torque(int leg, int motor, float tau);
void board_motors_off(void);                        /* zero torque on every motor, safe from a fault handler */

#endif
