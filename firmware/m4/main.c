/* Bare-metal Cortex-M4 harness: replays a gbp_core script (firmware/vectors) read from the host
 * over semihosting, checks it against the recorded Python outputs (replay_gbp.c, built with
 * REPLAY_M4) and prints SysTick ticks spent in gbp_iterate. `calibrate N` instead prints the
 * ticks of N passes of a two-instruction loop. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "m4_timer.h"

int replay_main(int argc, char **argv);

int main(int argc, char **argv) {
    m4_timer_start();
    if (argc > 2 && strcmp(argv[1], "calibrate") == 0) {
        uint32_t n = (uint32_t)strtoul(argv[2], NULL, 10);
        printf("calibrate loops %lu ticks %llu\n", (unsigned long)n, (unsigned long long)m4_calibrate(n));
        return 0;
    }
    return replay_main(argc, argv);
}
