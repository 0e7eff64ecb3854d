/* STM32F303VC clock tree, independent watchdog and SysTick (register map and bit positions:
 * ST RM0316, sections RCC, FLASH, IWDG; ARM v7-M ARM for SysTick). */
#include "system.h"

#include "board.h"

#define RCC_CR (*(volatile uint32_t *)0x40021000u)
#define RCC_CFGR (*(volatile uint32_t *)0x40021004u)
#define RCC_CFGR2 (*(volatile uint32_t *)0x4002102Cu)
#define FLASH_ACR (*(volatile uint32_t *)0x40022000u)
#define IWDG_KR (*(volatile uint32_t *)0x40003000u)
#define IWDG_PR (*(volatile uint32_t *)0x40003004u)
#define IWDG_RLR (*(volatile uint32_t *)0x40003008u)
#define IWDG_SR (*(volatile uint32_t *)0x4000300Cu)
#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)

#define RCC_CR_HSEON (1u << 16)
#define RCC_CR_HSERDY (1u << 17)
#define RCC_CR_PLLON (1u << 24)
#define RCC_CR_PLLRDY (1u << 25)
#define RCC_CFGR_SW_PLL 2u
#define RCC_CFGR_SWS_MASK (3u << 2)
#define RCC_CFGR_SWS_PLL (2u << 2)
#define RCC_CFGR_PPRE1_DIV2 (4u << 8)      /* APB1 at most 36 MHz */
#define RCC_CFGR_PLLSRC_HSE (1u << 16)     /* HSE / PREDIV; 0: HSI / 2 */
#define RCC_CFGR_PLLMUL(m) ((uint32_t)((m) - 2) << 18)
#define FLASH_ACR_PRFTBE (1u << 4)
#define FLASH_ACR_LATENCY_2 2u             /* two wait states for 48 < SYSCLK <= 72 MHz */

#define HSE_HZ 8000000u                    /* the mainboard's crystal */
#define HSI_HZ 8000000u
#define WAIT_LOOPS 100000u                 /* bounded waits: a dead oscillator must not hang boot */

/* Every clock this file can end up on gives an exact SysTick period at the control rate. */
#if (HSE_HZ * 9u) % BOARD_CONTROL_RATE_HZ != 0 || (HSI_HZ / 2u * 16u) % BOARD_CONTROL_RATE_HZ != 0 || \
    HSI_HZ % BOARD_CONTROL_RATE_HZ != 0
#error "BOARD_CONTROL_RATE_HZ must divide every possible core clock (72, 64, 8 MHz)"
#endif
#if (HSE_HZ * 9u) / BOARD_CONTROL_RATE_HZ > 0x1000000u
#error "SysTick reload exceeds 24 bits at this control rate"
#endif

static int wait_set(volatile uint32_t *reg, uint32_t mask, uint32_t value)
{
    uint32_t i;
    for (i = 0; i < WAIT_LOOPS; ++i) {
        if ((*reg & mask) == value) return 1;
    }
    return 0;
}

/* 72 MHz from the 8 MHz HSE through the PLL (x9); if the crystal does not start, 64 MHz from
 * HSI / 2 (x16); if the PLL does not lock, the 8 MHz HSI the MCU left reset on. */
uint32_t system_clock_init(void)
{
    uint32_t hz, cfgr = RCC_CFGR_PPRE1_DIV2;
    FLASH_ACR = FLASH_ACR_PRFTBE | FLASH_ACR_LATENCY_2;  /* before the clock goes up */
    RCC_CR |= RCC_CR_HSEON;
    if (wait_set(&RCC_CR, RCC_CR_HSERDY, RCC_CR_HSERDY)) {
        RCC_CFGR2 = 0u;                                   /* PREDIV /1 */
        cfgr |= RCC_CFGR_PLLSRC_HSE | RCC_CFGR_PLLMUL(9);
        hz = HSE_HZ * 9u;
    } else {
        RCC_CR &= ~RCC_CR_HSEON;
        cfgr |= RCC_CFGR_PLLMUL(16);
        hz = HSI_HZ / 2u * 16u;
    }
    RCC_CFGR = cfgr;
    RCC_CR |= RCC_CR_PLLON;
    if (!wait_set(&RCC_CR, RCC_CR_PLLRDY, RCC_CR_PLLRDY)) return HSI_HZ;
    RCC_CFGR = cfgr | RCC_CFGR_SW_PLL;
    if (!wait_set(&RCC_CFGR, RCC_CFGR_SWS_MASK, RCC_CFGR_SWS_PLL)) return HSI_HZ;
    return hz;
}

/* IWDG on the ~40 kHz LSI (30-50 kHz): prescaler /8, reload 25 -> 4 to 6.7 ms. Four missed
 * ticks in a row reset the MCU; the tick kicks it. */
void system_watchdog_start(void)
{
    IWDG_KR = 0x5555u;  /* unlock PR and RLR */
    IWDG_PR = 1u;       /* /8 */
    IWDG_RLR = 25u;
    (void)wait_set(&IWDG_SR, 3u, 0u);
    IWDG_KR = 0xCCCCu;  /* start; cannot be stopped again */
    IWDG_KR = 0xAAAAu;
}

void system_watchdog_kick(void) { IWDG_KR = 0xAAAAu; }

void system_systick_start(uint32_t ticks_per_period)
{
    SYST_RVR = ticks_per_period - 1u;
    SYST_CVR = 0u;
    SYST_CSR = 7u;  /* processor clock, interrupt, enable */
}
