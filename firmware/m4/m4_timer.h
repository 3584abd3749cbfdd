/* Time base of the Cortex-M4 harness: SysTick on the core clock, 24-bit, with an overflow
 * count kept by its interrupt. Under QEMU with -icount the count follows executed
 * instructions (see firmware/README.md for the calibration to instructions). */
#ifndef M4_TIMER_H
#define M4_TIMER_H

#include <stdint.h>

/* Start SysTick at the core clock, counting down from 2^24 - 1. */
void m4_timer_start(void);

/* SysTick ticks since m4_timer_start. */
uint64_t m4_ticks(void);

/* Ticks spent in `loops` passes of a two-instruction loop (subs; bne), for calibration. */
uint64_t m4_calibrate(uint32_t loops);

#endif
