#ifndef CONTROL_H
#define CONTROL_H

/* Motor-angle zero and direction calibration of one motor: angle = sign * count * lsb + offset. */
typedef struct {
    float offset;
    float sign;
} motor_calibration;

void control_init(void);
int control_tick(void);   /* one 1 kHz tick: sensors -> generated controller -> motor torques */

#endif
