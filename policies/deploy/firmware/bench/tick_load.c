/* See tick_load.h. Frames are built as docs/protocol.md section 2 says: header || payload || CRC-32/
 * MPEG-2 (little-endian), COBS, 0x00. */
#include "tick_load.h"

#include <string.h>

#include "dp_core.h"
#include "dp_params.h"

static void put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}

static void put_u32(uint8_t *p, uint32_t v)
{
    for (int i = 0; i < 4; i++) {
        p[i] = (uint8_t)(v >> (8 * i));
    }
}

static void put_f32(uint8_t *p, float f)
{
    uint32_t v;
    memcpy(&v, &f, 4);
    put_u32(p, v);
}

static uint16_t next_seq(tick_load_t *L)
{
    L->seq = (uint16_t)(L->seq + 1u);
    if (L->seq == 0u) {
        L->seq = 1u;
    }
    return L->seq;
}

/* One frame of type `type` with `len` payload bytes; returns the encoded size (delimiter included). */
static size_t frame(tick_load_t *L, uint8_t type, const uint8_t *payload, uint16_t len, uint8_t *out)
{
    uint8_t body[8 + 128 + 4];
    body[0] = DP_PROTOCOL_VERSION;
    body[1] = type;
    put_u16(body + 2, next_seq(L));
    put_u16(body + 4, len);
    put_u16(body + 6, 0u);
    if (len != 0u) {
        memcpy(body + 8, payload, len);
    }
    put_u32(body + 8 + len, dp_crc32_mpeg2(body, 8u + len));
    size_t n = dp_cobs_encode(body, 8u + len + 4u, out);
    out[n] = 0u;
    return n + 1u;
}

static float uniform(tick_load_t *L, float lo, float hi)
{
    L->rng ^= L->rng << 13;
    L->rng ^= L->rng >> 17;
    L->rng ^= L->rng << 5;
    return lo + (hi - lo) * (float)(L->rng >> 8) * (1.0f / 16777216.0f);
}

static size_t segment(tick_load_t *L, uint8_t *out)
{
    uint8_t pl[4 + 4 * DP_N_JOINTS] = {DP_N_JOINTS, 0u, 0u, 0u};
    for (int j = 0; j < DP_N_JOINTS; j++) {
        float mid = 0.5f * (DP_ARM_LO[j] + DP_ARM_HI[j]), half = 0.5f * (DP_ARM_HI[j] - DP_ARM_LO[j]);
        put_f32(pl + 4 + 4 * j, uniform(L, mid - 0.5f * half, mid + 0.5f * half));
    }
    return frame(L, DP_MSG_SEGMENT, pl, sizeof pl, out);
}

void tick_load_init(tick_load_t *L, int busy, uint32_t ticks)
{
    L->busy = busy;
    L->ticks = ticks;
    L->rng = 0x2545F491u;
    L->seq = 0u;
}

size_t tick_load_bytes(tick_load_t *L, uint32_t t, uint8_t *out, size_t cap)
{
    size_t n = 0;
    (void)cap; /* at most a CONFIG, a HEARTBEAT, a SEGMENT and a bad SEGMENT: < 256 bytes */
    if (t == 0u) {
        uint8_t pl[16] = {DP_PROTOCOL_VERSION, DP_N_JOINTS, 0u, 0u};
        put_f32(pl + 4, 0.001f);
        put_f32(pl + 8, 0.05f);
        put_f32(pl + 12, L->busy ? 0.002f : 0.02f);
        return frame(L, DP_MSG_HANDSHAKE, pl, sizeof pl, out);
    }
    if (t == 2u) {
        uint8_t pl[4 + 16 * DP_N_JOINTS] = {DP_N_JOINTS, 0u, 0u, 0u};
        for (int j = 0; j < DP_N_JOINTS; j++) {
            put_f32(pl + 4 + 4 * j, DP_ARM_V_MAX[j]);
            put_f32(pl + 4 + 4 * (DP_N_JOINTS + j), DP_ARM_A_MAX[j]);
            put_f32(pl + 4 + 4 * (2 * DP_N_JOINTS + j), DP_ARM_LO_HI[j]);
            put_f32(pl + 4 + 4 * (3 * DP_N_JOINTS + j), DP_ARM_HI_HI[j]);
        }
        return frame(L, DP_MSG_CONFIG, pl, sizeof pl, out);
    }
    if (t < 10u) {
        return 0;
    }
    if (t % 50u == 0u) {
        uint8_t pl[4];
        put_u32(pl, t);
        n += frame(L, DP_MSG_HEARTBEAT, pl, sizeof pl, out + n);
    }
    if (L->busy && t % 500u == 250u) {
        n += frame(L, DP_MSG_STOP, NULL, 0u, out + n);
    } else if (L->busy && t == L->ticks / 2u) {
        n += frame(L, DP_MSG_ESTOP, NULL, 0u, out + n);
    } else if (L->busy && t == L->ticks / 2u + 300u) {
        n += frame(L, DP_MSG_CLEAR, NULL, 0u, out + n);
    } else if (L->busy || t % 20u == 0u) {
        n += segment(L, out + n);
    }
    if (L->busy && t % 100u == 37u) {
        n += segment(L, out + n); /* two in one tick: all a 921 600 baud line delivers in 1 ms (92 bytes) */
    }
    if (L->busy && t % 97u == 0u) {
        size_t m = segment(L, out + n);
        out[n + 5u] ^= 0x40u; /* a flipped bit inside the frame: COBS or CRC rejects it */
        n += m;
    }
    return n;
}
