/* SysTick time base and the vector table of the bare-metal Cortex-M4 harness (mps2-an386
 * under QEMU). The C library (newlib with rdimon: semihosting stdio) provides _start. */
#include "m4_timer.h"

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)

static volatile uint32_t overflows;

void m4_timer_start(void) {
    SYST_CSR = 0;
    SYST_RVR = 0xFFFFFFu;
    SYST_CVR = 0;
    overflows = 0;
    SYST_CSR = 7u; /* enable, interrupt, core clock */
}

uint64_t m4_ticks(void) {
    uint32_t a, v, b;
    do {
        a = overflows;
        v = SYST_CVR;
        b = overflows;
    } while (a != b);
    return ((uint64_t)a << 24) + (0xFFFFFFu - v);
}

uint64_t m4_calibrate(uint32_t loops) {
    uint64_t t0 = m4_ticks(), t1;
    __asm__ volatile("1: subs %0, %0, #1\n\tbne 1b" : "+r"(loops) : : "cc");
    t1 = m4_ticks();
    return t1 - t0;
}

void m4_systick_handler(void) { overflows++; }

static void m4_fault(void) {
    for (;;) {
    }
}

extern void _start(void);
extern uint32_t __stack_top;

__attribute__((section(".vectors"), used)) static void (*const vectors[16])(void) = {
    (void (*)(void))(&__stack_top), _start, m4_fault, m4_fault, m4_fault, m4_fault, m4_fault, 0, 0, 0, 0,
    m4_fault, m4_fault, 0, m4_fault, m4_systick_handler,
};
