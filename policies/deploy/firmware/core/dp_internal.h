/* Between the core's files (not for the board layer). */
#ifndef DP_INTERNAL_H
#define DP_INTERNAL_H

#include "dp_core.h"
#include "dp_ff.h"

#define N DP_N_JOINTS

/* A planned segment in float-float, before it is stored as float32 (dp_segment_t). */
typedef struct {
    uint32_t n; /* duration in ticks */
    dp_ff T;    /* n / 1000 s */
    dp_ff q0[N], v0[N], q1[N], ta[N], td[N], aa[N], vc[N], ad[N];
} dp_plan_t;

/* trapezoid.plan from (q0, v0) to q1 at rest, v0 within +-v_max: the straight line from rest, the
 * line from a state moving along it, else every joint's own profile, all arriving together. */
void dp_plan(dp_plan_t *p, const dp_ff q0[N], const dp_ff v0[N], const dp_ff q1[N], const float v_max[N],
             const float a_max[N]);
/* trapezoid.brake from (q0, v0) at a (harder where the stop would leave [lo, hi]). */
void dp_brake(dp_plan_t *p, const dp_ff q0[N], const dp_ff v0[N], const dp_ff a[N], const dp_ff lo[N],
              const dp_ff hi[N]);
/* checks.limit_violation: the path leaves [q_min, q_max] by more than 1e-6, or a speed or acceleration
 * exceeds its limit by more than 1e-4 (relative). */
int dp_plan_violates(const dp_plan_t *p, const float q_min[N], const float q_max[N], const float v_max[N],
                     const float a_max[N]);
/* The float32 segment (0), or -1 where a value is not finite (the firmware's failed assertion). */
int dp_plan_store(const dp_plan_t *p, dp_segment_t *s, int is_stop);
/* The setpoint k ticks into the segment (float32: the servos'). */
void dp_sample(const dp_segment_t *s, uint32_t k, float q[N], float qd[N]);
/* The same in float-float with trapezoid's own formula (k < T): where a re-plan or a stop starts. */
void dp_sample_x(const dp_segment_t *s, uint32_t k, dp_ff q[N], dp_ff qd[N]);
/* x clipped to [lo, hi] */
dp_ff dp_clip(dp_ff x, dp_ff lo, dp_ff hi);

/* Whole ticks of a duration: max(ceil(t / tick - 1e-9), 1) (trapezoid._round_up). */
uint32_t dp_ticks_up(dp_ff t);

/* Frames: the receiver's checks after COBS (too_short .. bad_value), DP_RX_* of the failed one or
 * DP_RX_FRAMES; a passed or bad_value frame fills type and seq (bad_value: the header is trusted). */
typedef struct {
    uint8_t type;
    uint16_t seq;
    uint8_t n;           /* joint count of the arrays */
    uint8_t u8a, u8b;    /* HANDSHAKE version, n_joints; SEGMENT start_mode */
    uint32_t u32;        /* HEARTBEAT host_time_ms */
    float f[3];          /* HANDSHAKE tick, heartbeat_period, telemetry_period */
    const float *arr;    /* CONFIG v_max | a_max | q_min | q_max, SEGMENT q1 (n each, in scratch) */
} dp_msg_t;
int dp_frame_parse(const uint8_t *raw, size_t len, dp_crc_fn crc, dp_msg_t *m, float *scratch);
/* The urgent kind (1 STOP, 2 ESTOP) of a well-formed STOP or ESTOP chunk (no delimiter), else 0. */
int dp_frame_urgent(const uint8_t *chunk, size_t len, dp_crc_fn crc);
/* Body (header + payload) into out with CRC and COBS and the delimiter; its length. */
size_t dp_frame_encode(uint8_t type, uint16_t seq, const uint8_t *payload, size_t n, dp_crc_fn crc,
                       uint8_t *out);

#endif /* DP_INTERNAL_H */
