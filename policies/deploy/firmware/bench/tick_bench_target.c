/* The tick benchmark on the Cortex-M4F (the board or QEMU's netduinoplus2): tick_bench.c's loop around
 * the core, on the same stream (tick_load.c), timed with SysTick as a free-running 24-bit counter of
 * HCLK cycles. Results go to USART2 (board.c's diagnostic port) as one line per load:
 *
 *   dpbench load=busy ticks=N max_counts=C worst_tick=K mean_counts=M applied=A telemetry=T tx_fnv1a=D
 *
 * On the chip a count is a CPU cycle. Under QEMU with -icount shift=0 one instruction takes 1 ns of
 * the board's 168 MHz clock, so counts x 1e9 / 168e6 are instructions. Then it idles. Replaces
 * board.c's main (weak); SysTick and the USART interrupts stay off. */
#include <stdint.h>

#include "board.h"
#include "dp_core.h"
#include "stm32f4.h"
#include "tick_load.h"

#ifndef BENCH_TICKS
#define BENCH_TICKS 10000u
#endif

static dp_core_t core;
static uint8_t in[512];
static uint8_t out[DP_TX_CAP];

static void run(int busy)
{
    tick_load_t load;
    tick_load_init(&load, busy, BENCH_TICKS);
    dp_core_init(&core, NULL);
    float q[DP_N_JOINTS] = {0.0f, 0.30f, 0.0f, 0.0f, 0.0f, 0.0f}, qd[DP_N_JOINTS] = {0}, tau[DP_N_JOINTS] = {0};
    (void)dp_core_set_hold(&core, q);
    uint32_t max = 0, worst = 0, digest = FNV1A_INIT;
    uint64_t sum = 0;
    for (uint32_t t = 0; t < BENCH_TICKS; t++) {
        size_t n = tick_load_bytes(&load, t, in, sizeof in);
        uint32_t start = SYST_CVR;
        if (n != 0u) {
            dp_core_rx(&core, in, n);
        }
        dp_core_feedback(&core, q, qd, tau);
        dp_core_drive_faults(&core, 0u);
        dp_core_tick(&core);
        dp_core_setpoint(&core, q, qd);
        size_t sent = dp_core_tx(&core, out, sizeof out);
        uint32_t used = (start - SYST_CVR) & 0x00FFFFFFu;
        digest = fnv1a(digest, out, sent);
        sum += used;
        if (used > max) {
            max = used;
            worst = t;
        }
    }
    const dp_stats_t *st = dp_core_stats(&core);
    board_diag_put(busy ? "dpbench load=busy" : "dpbench load=nominal");
    board_diag_num(" ticks=", BENCH_TICKS);
    board_diag_num(" max_counts=", max);
    board_diag_num(" worst_tick=", worst);
    board_diag_num(" mean_counts=", (uint32_t)(sum / BENCH_TICKS));
    board_diag_num(" applied=", st->applied);
    board_diag_num(" telemetry=", st->telemetry_sent);
    board_diag_num(" frames=", st->rx[DP_RX_FRAMES]);
    board_diag_num(" tx_fnv1a=", digest);
    board_diag_put("\r\n");
}

int main(void)
{
    board_clock_init();
    board_usart_init();
    SYST_RVR = 0x00FFFFFFu;
    SYST_CVR = 0u;
    SYST_CSR = SYST_CSR_CLKSOURCE | SYST_CSR_ENABLE; /* no interrupt: a cycle counter */
    run(1);
    run(0);
    board_diag_put("dpbench done\r\n");
    for (;;) {
        __asm volatile("wfi");
    }
}
