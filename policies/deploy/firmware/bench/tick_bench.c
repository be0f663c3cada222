/* Worst-case time of one 1 kHz tick of the firmware core on this machine (the host build).
 *
 *   tick_bench busy|nominal TICKS REPEATS [TX_OUT]
 *
 * Each tick does what the board's SysTick handler does (board/board.c): dp_core_rx of that tick's bytes
 * (tick_load.c: the same stream the Cortex-M4F image runs in tick_bench_target.c), dp_core_feedback of an
 * ideal servo (the previous setpoint), dp_core_drive_faults, dp_core_tick, dp_core_setpoint, dp_core_tx.
 * Only that is timed; the stream is generated before. The run is repeated REPEATS times from
 * dp_core_init; each tick's time is its minimum over the repeats (its own cost, without the scheduler's
 * interruptions), and the raw maximum is reported beside it. TX_OUT receives the output bytes of the
 * first run (for the caller to decode). Prints one JSON object; "tx_fnv1a" digests the output stream,
 * equal to the target's when both computed the same bytes. */

#define _POSIX_C_SOURCE 199309L
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "dp_core.h"
#include "tick_load.h"

static dp_core_t core;

static double now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv)
{
    if (argc < 4) {
        fprintf(stderr, "usage: %s busy|nominal TICKS REPEATS [TX_OUT]\n", argv[0]);
        return 2;
    }
    int busy = strcmp(argv[1], "busy") == 0;
    uint32_t n_ticks = (uint32_t)strtoul(argv[2], NULL, 10);
    int repeats = atoi(argv[3]);
    FILE *tx_out = argc > 4 ? fopen(argv[4], "wb") : NULL;

    /* the stream, generated once: offsets of each tick's bytes */
    tick_load_t load;
    tick_load_init(&load, busy, n_ticks);
    uint32_t *off = malloc((n_ticks + 1u) * sizeof *off);
    uint8_t *bytes = malloc((size_t)n_ticks * 512u);
    off[0] = 0;
    for (uint32_t t = 0; t < n_ticks; t++) {
        off[t + 1] = off[t] + (uint32_t)tick_load_bytes(&load, t, bytes + off[t], 512u);
    }

    double *best = malloc(n_ticks * sizeof *best);
    double raw_max = 0.0;
    uint8_t out[DP_TX_CAP];
    unsigned long tx_total = 0;
    uint32_t digest = FNV1A_INIT;
    for (int r = 0; r < repeats; r++) {
        dp_core_init(&core, NULL);
        float q[DP_N_JOINTS] = {0.0f, 0.30f, 0.0f, 0.0f, 0.0f, 0.0f}, qd[DP_N_JOINTS] = {0}, tau[DP_N_JOINTS] = {0};
        (void)dp_core_set_hold(&core, q);
        for (uint32_t t = 0; t < n_ticks; t++) {
            double t0 = now_ns();
            if (off[t + 1] > off[t]) {
                dp_core_rx(&core, bytes + off[t], off[t + 1] - off[t]);
            }
            dp_core_feedback(&core, q, qd, tau);
            dp_core_drive_faults(&core, 0u);
            dp_core_tick(&core);
            dp_core_setpoint(&core, q, qd);
            size_t sent = dp_core_tx(&core, out, sizeof out);
            double dt = now_ns() - t0;
            if (r == 0) {
                best[t] = dt;
                digest = fnv1a(digest, out, sent);
                if (tx_out) {
                    fwrite(out, 1, sent, tx_out);
                }
                tx_total += sent;
            } else if (dt < best[t]) {
                best[t] = dt;
            }
            if (dt > raw_max) {
                raw_max = dt;
            }
        }
    }
    if (tx_out) {
        fclose(tx_out);
    }
    const dp_stats_t *st = dp_core_stats(&core);
    uint32_t worst = 0;
    for (uint32_t t = 1; t < n_ticks; t++) {
        if (best[t] > best[worst]) {
            worst = t;
        }
    }
    double worst_ns = best[worst];
    qsort(best, n_ticks, sizeof *best, cmp_double);
    double sum = 0.0;
    for (uint32_t t = 0; t < n_ticks; t++) {
        sum += best[t];
    }
    printf("{\"load\": \"%s\", \"ticks\": %u, \"repeats\": %d, \"max_ns\": %.1f, \"worst_tick\": %u, "
           "\"p999_ns\": %.1f, \"p50_ns\": %.1f, \"mean_ns\": %.1f, \"raw_max_ns\": %.1f, \"tx_bytes\": %lu, "
           "\"tx_fnv1a\": %u, \"applied\": %u, \"telemetry\": %u, \"frames\": %u}\n",
           busy ? "busy" : "nominal", n_ticks, repeats, worst_ns, worst, best[(size_t)(0.999 * (n_ticks - 1))],
           best[n_ticks / 2], sum / n_ticks, raw_max, tx_total, digest, st->applied, st->telemetry_sent,
           st->rx[DP_RX_FRAMES]);
    return 0;
}
