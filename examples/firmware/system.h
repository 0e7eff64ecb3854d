#ifndef SYSTEM_H
#define SYSTEM_H

#include <stdint.h>

uint32_t system_clock_init(void);         /* returns the core clock it set up (Hz) */
void system_watchdog_start(void);
void system_watchdog_kick(void);
void system_systick_start(uint32_t ticks_per_period);

#endif
