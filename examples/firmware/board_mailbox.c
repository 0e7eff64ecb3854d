/* A board for bring-up and emulation: sensors and motors are words in RAM (a "mailbox")
 * that a debugger or an emulator reads and writes. Replace with the real drivers. */
#include "board.h"

volatile uint16_t mailbox_encoder[BOARD_LEGS][2];
volatile float mailbox_pitch;
volatile float mailbox_pitch_rate;
volatile float mailbox_torque[BOARD_LEGS][2];
volatile uint32_t mailbox_at_rest;   /* nonzero: held still before the release */

uint16_t board_encoder_count(int leg, int motor) { return mailbox_encoder[leg][motor]; }
float board_imu_pitch(void) { return mailbox_pitch; }
float board_imu_pitch_rate(void) { return mailbox_pitch_rate; }
int board_robot_at_rest(void) { return mailbox_at_rest != 0u; }
void board_set_motor_torque(int leg, int motor, float tau) { mailbox_torque[leg][motor] = tau; }

void board_motors_off(void)
{
    int leg;
    for (leg = 0; leg < BOARD_LEGS; ++leg) {
        mailbox_torque[leg][0] = 0.0f;
        mailbox_torque[leg][1] = 0.0f;
    }
}
