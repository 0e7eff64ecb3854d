/* Minimal Cortex-M4F startup for the STM32F303VC: vector table, .data/.bss set-up,
 * FPU enable, SysTick at 1 kHz from the 72 MHz core clock, control tick in its handler. */
#include <stdint.h>

#include "control.h"

#define CORE_CLOCK_HZ 72000000u
#define CONTROL_RATE_HZ 1000u

#define SCB_CPACR (*(volatile uint32_t *)0xE000ED88u)
#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)

extern uint32_t _sidata, _sdata, _edata, _sbss, _ebss, _estack;
int main(void);
void Reset_Handler(void);
void Default_Handler(void);
void SysTick_Handler(void);

volatile uint32_t control_ticks;
volatile int32_t control_status;

/* Word 0 is the initial stack pointer, then the 15 system exception handlers. */
typedef struct {
    uint32_t *initial_sp;
    void (*handlers[15])(void);
} vector_table;

__attribute__((section(".isr_vector"), used))
static const vector_table vectors = {
    &_estack,
    {Reset_Handler, Default_Handler, Default_Handler, Default_Handler, Default_Handler, Default_Handler, 0, 0, 0, 0,
     Default_Handler, Default_Handler, 0, Default_Handler, SysTick_Handler},
};

void Reset_Handler(void)
{
    uint32_t *src = &_sidata, *dst = &_sdata;
    while (dst < &_edata) *dst++ = *src++;
    for (dst = &_sbss; dst < &_ebss;) *dst++ = 0u;
    SCB_CPACR |= (0xFu << 20);  /* CP10, CP11 full access: the single-precision FPU */
    __asm volatile("dsb\n\tisb");
    (void)main();
    for (;;) {
    }
}

void Default_Handler(void)
{
    for (;;) {
    }
}

void SysTick_Handler(void)
{
    control_status = control_tick();
    control_ticks++;
}

int main(void)
{
    control_init();
    SYST_RVR = CORE_CLOCK_HZ / CONTROL_RATE_HZ - 1u;
    SYST_CVR = 0u;
    SYST_CSR = 7u;  /* core clock, interrupt, enable */
    for (;;) {
        __asm volatile("wfi");
    }
}
