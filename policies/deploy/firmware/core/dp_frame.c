/* Frames (docs/protocol.md, section 2): the receiver's checks 2-8 on a COBS-decoded chunk, in the
 * order policies/deploy/protocol.py makes them (its Decoder is the emulator's receiver), and the
 * encoding of the MCU's own frames. */

#include <string.h>

#include "dp_internal.h"

static uint16_t le16(const uint8_t *p) { return (uint16_t)(p[0] | (uint16_t)p[1] << 8); }
static uint32_t le32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}
static float lef(const uint8_t *p)
{
    uint32_t u = le32(p);
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}
static int finite_f(float x) { return x - x == 0.0f; }

/* Scalar head of each payload (its struct size) and its per-joint float32 arrays. */
static int layout(uint8_t type, size_t *head, unsigned *arrays)
{
    *arrays = 0u;
    switch (type) {
    case DP_MSG_HANDSHAKE: *head = 16u; return 1;
    case DP_MSG_HANDSHAKE_ACK: *head = 12u; return 1;
    case DP_MSG_CONFIG: *head = 4u; *arrays = 4u; return 1;
    case DP_MSG_SEGMENT: *head = 4u; *arrays = 1u; return 1;
    case DP_MSG_STOP: case DP_MSG_ESTOP: case DP_MSG_CLEAR: *head = 0u; return 1;
    case DP_MSG_HEARTBEAT: *head = 4u; return 1;
    case DP_MSG_TELEMETRY: *head = 12u; *arrays = 3u; return 1;
    case DP_MSG_ACK: case DP_MSG_NACK: *head = 4u; return 1;
    default: return 0;
    }
}

static int known_type(unsigned t)
{
    size_t h;
    unsigned a;
    return t <= 0xFFu && layout((uint8_t)t, &h, &a);
}

static int known_reason(unsigned r) { return (r >= 1u && r <= 9u) || r == 11u; }

int dp_frame_parse(const uint8_t *raw, size_t len, dp_crc_fn crc, dp_msg_t *m, float *scratch)
{
    const uint8_t *pl;
    size_t plen, head, length, i;
    unsigned arrays, n = 0u;
    if (len < 12u) {
        return DP_RX_TOO_SHORT;
    }
    if (crc(raw, len - 4u) != le32(raw + len - 4u)) {
        return DP_RX_CRC_ERROR;
    }
    if (raw[0] != DP_PROTOCOL_VERSION) {
        return DP_RX_BAD_VERSION;
    }
    if (le16(raw + 6) != 0u) {
        return DP_RX_BAD_HEADER;
    }
    if (!layout(raw[1], &head, &arrays)) {
        return DP_RX_UNKNOWN_TYPE;
    }
    pl = raw + 8;
    plen = len - 12u;
    length = le16(raw + 4);
    if (length != plen || length % 4u != 0u || length > DP_MAX_PAYLOAD) {
        return DP_RX_BAD_LENGTH;
    }
    m->type = raw[1];
    m->seq = le16(raw + 2);
    m->n = 0u;
    m->arr = scratch;
    /* Message.unpack: the head, its reserved fields, the joint count, the exact size, the values */
    if (plen < head) {
        return DP_RX_BAD_LENGTH;
    }
    switch (m->type) {
    case DP_MSG_HANDSHAKE: if (le16(pl + 2) != 0u) return DP_RX_BAD_VALUE; break;
    case DP_MSG_CONFIG: if (pl[1] != 0u || le16(pl + 2) != 0u) return DP_RX_BAD_VALUE; n = pl[0]; break;
    case DP_MSG_SEGMENT: if (le16(pl + 2) != 0u) return DP_RX_BAD_VALUE; n = pl[0]; break;
    case DP_MSG_TELEMETRY: if (pl[11] != 0u) return DP_RX_BAD_VALUE; n = pl[6]; break;
    case DP_MSG_ACK: if (pl[3] != 0u) return DP_RX_BAD_VALUE; break;
    default: break;
    }
    if (arrays != 0u && (n < 1u || n > DP_MAX_JOINTS)) {
        return DP_RX_BAD_VALUE;
    }
    if (plen != head + 4u * n * arrays) {
        return DP_RX_BAD_LENGTH;
    }
    for (i = 0; i < (size_t)n * arrays; i++) {
        scratch[i] = lef(pl + head + 4u * i);
        if (!finite_f(scratch[i])) {
            return DP_RX_BAD_VALUE;
        }
    }
    m->n = (uint8_t)n;
    switch (m->type) {
    case DP_MSG_HANDSHAKE:
        m->u8a = pl[0];
        m->u8b = pl[1];
        for (i = 0; i < 3u; i++) {
            m->f[i] = lef(pl + 4u + 4u * i);
            if (!finite_f(m->f[i]) || !(m->f[i] > 0.0f)) {
                return DP_RX_BAD_VALUE;
            }
        }
        if (m->u8b < 1u || m->u8b > DP_MAX_JOINTS || !(m->f[1] <= 1.0f) || !(m->f[2] <= 1.0f)) {
            return DP_RX_BAD_VALUE;
        }
        break;
    case DP_MSG_HANDSHAKE_ACK:
        if (pl[1] < 1u || pl[1] > DP_MAX_JOINTS || !finite_f(lef(pl + 4)) || !(lef(pl + 4) > 0.0f)) {
            return DP_RX_BAD_VALUE;
        }
        break;
    case DP_MSG_CONFIG:
        for (i = 0; i < n; i++) {
            if (!(scratch[i] > 0.0f) || !(scratch[n + i] > 0.0f) || !(scratch[2u * n + i] <= scratch[3u * n + i])) {
                return DP_RX_BAD_VALUE;
            }
        }
        break;
    case DP_MSG_SEGMENT:
        m->u8b = pl[1];
        if (pl[1] > 1u) {
            return DP_RX_BAD_VALUE; /* start_mode not a StartMode */
        }
        break;
    case DP_MSG_HEARTBEAT: m->u32 = le32(pl); break;
    case DP_MSG_TELEMETRY: if (pl[10] > 4u) return DP_RX_BAD_VALUE; break;
    case DP_MSG_ACK: if (!known_type(pl[2])) return DP_RX_BAD_VALUE; break;
    case DP_MSG_NACK: if (!known_type(pl[2]) || !known_reason(pl[3])) return DP_RX_BAD_VALUE; break;
    default: break;
    }
    return DP_RX_FRAMES;
}

int dp_frame_urgent(const uint8_t *chunk, size_t len, dp_crc_fn crc)
{
    uint8_t raw[13];
    dp_msg_t m;
    float none[1];
    long n;
    if (len != 13u) { /* COBS of the 12-byte body of a STOP or ESTOP */
        return 0;
    }
    n = dp_cobs_decode(chunk, len, raw);
    if (n != 12 || dp_frame_parse(raw, 12u, crc, &m, none) != DP_RX_FRAMES) {
        return 0;
    }
    return m.type == DP_MSG_STOP ? 1 : (m.type == DP_MSG_ESTOP ? 2 : 0);
}

size_t dp_frame_encode(uint8_t type, uint16_t seq, const uint8_t *payload, size_t n, dp_crc_fn crc, uint8_t *out)
{
    uint8_t body[8u + 12u + 12u * DP_N_JOINTS + 4u];
    uint32_t c;
    size_t k;
    body[0] = DP_PROTOCOL_VERSION;
    body[1] = type;
    body[2] = (uint8_t)seq;
    body[3] = (uint8_t)(seq >> 8);
    body[4] = (uint8_t)n;
    body[5] = (uint8_t)(n >> 8);
    body[6] = 0u;
    body[7] = 0u;
    memcpy(body + 8, payload, n);
    c = crc(body, 8u + n);
    for (k = 0; k < 4u; k++) {
        body[8u + n + k] = (uint8_t)(c >> (8u * k));
    }
    k = dp_cobs_encode(body, 12u + n, out);
    out[k] = 0u;
    return k + 1u;
}
