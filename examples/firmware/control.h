#ifndef CONTROL_H
#define CONTROL_H

int control_init(void);   /* runs the header's self-test: 0 if the motors may be driven */
int control_tick(void);   /* one tick: sensors -> generated controller -> motor torques; status bits */

#endif
