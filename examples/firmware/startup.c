/* Minimal Cortex-M4F startup for the STM32F303VC: vector table, .data/.bss set-up, FPU,
 * clock tree, self-test, watchdog, SysTick at the header's rate, control tick in its handler. */
#include <stdint.h>

#include "board.h"
#include "control.h"
#include "system.h"

#define SCB_CPACR (*(volatile uint32_t *)0xE000ED88u)

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);
void Reset_Handler(void);
void Fault_Handler(void);
void SysTick_Handler(void);

volatile uint32_t control_ticks;
volatile int32_t control_status;
volatile int32_t control_self_test = -1;  /* the header's self-test result at boot */
volatile uint32_t control_core_hz;

/* Word 0 is the initial stack pointer, then the 15 system exception handlers. */
typedef struct {
    uint32_t *initial_sp;
    void (*handlers[15])(void);
} vector_table;

__attribute__((section(".isr_vector"), used))
static const vector_table vectors = {
    &_estack,
    {Reset_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler, Fault_Handler, 0, 0, 0, 0,
     Fault_Handler, Fault_Handler, 0, Fault_Handler, SysTick_Handler},
};

void Reset_Handler(void)
{
    uint32_t *src = &_sidata, *dst = &_sdata;
    while (dst < &_edata) *dst++ = *src++;
    for (dst = &_sbss; dst < &_ebss;) *dst++ = 0u;
    SCB_CPACR |= (0xFu << 20);  /* CP10, CP11 full access: the single-precision FPU */
    __asm volatile("dsb\n\tisb");
    (void)main();
    Fault_Handler();
}

/* NMI, HardFault, MemManage, BusFault, UsageFault and the rest: motors off, then spin without
 * kicking the watchdog, which resets the MCU (if it was started). */
void Fault_Handler(void)
{
    board_motors_off();
    for (;;) {
    }
}

void SysTick_Handler(void)
{
    control_status = control_tick();
    control_ticks++;
    system_watchdog_kick();
}

int main(void)
{
    const uint32_t hz = system_clock_init();
    control_core_hz = hz;
    board_motors_off();
    control_self_test = control_init();
    if (control_self_test != 0) {  /* compiled controller disagrees with modelgen: never drive */
        for (;;) {
            __asm volatile("wfi");
        }
    }
    system_watchdog_start();
    system_systick_start(hz / BOARD_CONTROL_RATE_HZ);
    for (;;) {
        __asm volatile("wfi");
    }
}
