/* Board interface of the example firmware: what the control tick reads and writes.
 * A real port implements these on the STM32F303 (SPI encoders, IMU EKF, motor PWM). */
#ifndef BOARD_H
#define BOARD_H

#include <stdint.h>

#define BOARD_LEGS 2            /* hind legs: they act in parallel as the virtual leg */
#define BOARD_ENCODER_BITS 12   /* AS5145B */

uint16_t board_encoder_count(int leg, int motor);   /* raw 12-bit count */
float board_imu_pitch(void);                        /* body pitch phi (rad), from the IMU's EKF */
void board_set_motor_torque(int leg, int motor, float tau);

#endif
