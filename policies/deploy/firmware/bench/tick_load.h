/* The benchmark's host side: the bytes a host sends on each tick, generated in C with the core's own
 * COBS and CRC so that the host build (tick_bench.c) and the Cortex-M4F image (tick_bench_target.c)
 * run exactly the same stream, and their outputs can be compared byte for byte.
 *
 * "busy" (the worst case): HANDSHAKE asking TELEMETRY every 2 ms (the fastest a 921 600 baud line
 * carries), CONFIG with the arm's limits, then an IMMEDIATE SEGMENT to a new random target (middle
 * half of every joint's range) on every tick, each re-planned from the moving setpoint, and two in one
 * tick every 100 (all that a 921 600 baud line delivers in 1 ms: 2 x 42 bytes); a HEARTBEAT
 * every 50 ticks, a STOP every 500 (the brake plan), one ESTOP and CLEAR, and a frame with a flipped
 * bit every 97 ticks (the CRC check's path). "nominal": TELEMETRY every 20 ms, a SEGMENT every 20
 * ticks, a HEARTBEAT every 50: what the host sends in operation. */
#ifndef DP_TICK_LOAD_H
#define DP_TICK_LOAD_H

#include <stddef.h>
#include <stdint.h>

typedef struct {
    int busy;
    uint32_t ticks; /* length of the run */
    uint32_t rng;
    uint16_t seq;
} tick_load_t;

void tick_load_init(tick_load_t *L, int busy, uint32_t ticks);
/* The bytes for tick t (t = 0, 1, ... in order) into out (cap >= 512); returns their count. */
size_t tick_load_bytes(tick_load_t *L, uint32_t t, uint8_t *out, size_t cap);

/* FNV-1a over a byte stream: equal output streams have equal digests. */
static inline uint32_t fnv1a(uint32_t h, const uint8_t *p, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        h = (h ^ p[i]) * 16777619u;
    }
    return h;
}
#define FNV1A_INIT 2166136261u

#endif /* DP_TICK_LOAD_H */
