/* The MCU state machine of docs/protocol.md, as policies/deploy/emulator/mcu.py runs it, on the 1 kHz
 * tick: the receive buffer (oldest bytes dropped, never a STOP or an ESTOP), the frames of one pass
 * (a SEGMENT before a stop in the same pass is dropped), handshake, config, newest-wins segments
 * planned from the core's own setpoint, the queue, stop, latched e-stop, watchdog, the drives'
 * faults, NACK reasons and telemetry.
 *
 * One tick, in the emulator's order (its physics step is this tick):
 *   1. the watchdog, if its deadline passed before this tick (it stops from where the setpoint stood);
 *   2. the segment clock: the setpoint of this tick (a finished segment holds its q1, the next queued
 *      one starts);
 *   3. the drives' monitor on the measured state (position limit, tracking, torque);
 *   4. telemetry when due;
 *   5. the frames received since the last tick, in arrival order. */

#include <string.h>

#include "dp_internal.h"
#include "dp_params.h"

#define HOST_TYPE(t)                                                                                          \
    ((t) == DP_MSG_HANDSHAKE || (t) == DP_MSG_CONFIG || (t) == DP_MSG_SEGMENT || (t) == DP_MSG_STOP ||         \
     (t) == DP_MSG_ESTOP || (t) == DP_MSG_CLEAR || (t) == DP_MSG_HEARTBEAT)

enum { REC_DATA = 1, REC_EMPTY = 2, REC_OVERLONG = 3 };

static uint32_t crc_soft(const uint8_t *d, size_t n) { return dp_crc32_mpeg2(d, n); }

/* --- options ------------------------------------------------------------------------------------------ */
void dp_core_default_options(dp_options_t *o)
{
    static const float track[N] = {0.3f, 0.05f, 0.3f, 0.3f, 0.3f, 0.3f};
    static const float margin[N] = {0.02f, 0.005f, 0.02f, 0.02f, 0.02f, 0.02f};
    int j;
    o->firmware = 0x00010000u;
    o->rx_buffer = DP_RX_CAP;
    o->queue_size = 4u;
    o->estop_decel = 4.0f;
    o->watchdog_misses = 3.0f;
    for (j = 0; j < N; j++) {
        o->tracking_limit[j] = track[j];
        o->limit_margin[j] = margin[j];
    }
    o->over_torque_time = 0.1f;
}

static int positive(float x) { return x - x == 0.0f && x > 0.0f; }

int dp_core_set_options(dp_core_t *c, const dp_options_t *o)
{
    int j;
    dp_ff x;
    if (o->rx_buffer < 2u * DP_MAX_ENCODED || o->rx_buffer > DP_RX_CAP || o->queue_size < 1u ||
        o->queue_size > DP_QUEUE_MAX || !positive(o->estop_decel) || !(o->estop_decel >= 1.0f) ||
        !positive(o->watchdog_misses) || !positive(o->over_torque_time) || !(o->over_torque_time < 1.0e6f)) {
        return -1;
    }
    for (j = 0; j < N; j++) {
        if (!positive(o->tracking_limit[j]) || !positive(o->limit_margin[j])) {
            return -1;
        }
    }
    c->opt = *o;
    for (j = 0; j < N; j++) {
        dp_ff lo = {DP_ARM_LO_HI[j], DP_ARM_LO_LO[j]}, hi = {DP_ARM_HI_HI[j], DP_ARM_HI_LO[j]};
        c->mon_lo[j] = ff_f(ff_sub(lo, ff(o->limit_margin[j])));
        c->mon_hi[j] = ff_f(ff_add(hi, ff(o->limit_margin[j])));
    }
    /* torque: ticks at the limit until they make over_torque_time (a float32 option: 1e-4 tick slack) */
    x = ff_sub(ff(o->over_torque_time), ff(1e-7f));
    c->torque_after = dp_ticks_up(x);
    return 0;
}

/* --- init ---------------------------------------------------------------------------------------------- */
static dp_ff arm_lo(int j)
{
    dp_ff x = {DP_ARM_LO_HI[j], DP_ARM_LO_LO[j]};
    return x;
}

static dp_ff arm_hi(int j)
{
    dp_ff x = {DP_ARM_HI_HI[j], DP_ARM_HI_LO[j]};
    return x;
}

/* Into the arm's range: the float64 one (ff) for the planning state ... */
static void hold_at(dp_core_t *c, const dp_ff q[N])
{
    int j;
    for (j = 0; j < N; j++) {
        c->hold[j] = dp_clip(q[j], arm_lo(j), arm_hi(j));
    }
}

/* ... and the float32 one inside it for what the servos get. */
static float servo_clip(float q, int j) { return q < DP_ARM_LO[j] ? DP_ARM_LO[j] : (q > DP_ARM_HI[j] ? DP_ARM_HI[j] : q); }

void dp_core_init(dp_core_t *c, dp_crc_fn crc)
{
    dp_options_t o;
    memset(c, 0, sizeof *c);
    c->crc = crc != NULL ? crc : crc_soft;
    dp_core_default_options(&o);
    (void)dp_core_set_options(c, &o);
    c->hb_period = 0.05f;
    c->tel_ticks = 20u;
    {
        static const float zero[N] = {0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f};
        int j;
        for (j = 0; j < N; j++) {
            c->run_a_max[j] = ff_quick(DP_ARM_A_MAX[j], DP_ARM_A_MAX_LO[j]);
        }
        (void)dp_core_set_hold_ff(c, DP_Q_PRE_PICK, zero);
        c->hold_set = 0u;
    }
}

static void refresh(dp_core_t *c);

int dp_core_set_hold_ff(dp_core_t *c, const float hi[N], const float lo[N])
{
    dp_ff q[N];
    int j;
    if (c->running || c->q_len) {
        return -1;
    }
    for (j = 0; j < N; j++) {
        q[j] = ff_two_sum(hi[j], lo[j]);
    }
    hold_at(c, q);
    c->hold_set = 1u;
    refresh(c);
    return 0;
}

int dp_core_set_hold(dp_core_t *c, const float q[N])
{
    static const float zero[N] = {0.0f, 0.0f, 0.0f, 0.0f, 0.0f, 0.0f};
    return dp_core_set_hold_ff(c, q, zero);
}

/* x is a number and not an infinity (without math.h: NaN fails x == x, an infinity x - x == 0). */
static int finite_f(float x) { return x == x && x - x == 0.0f; }

void dp_core_feedback(dp_core_t *c, const float q[N], const float qd[N], const float tau[N])
{
    int j, ok = 1;
    for (j = 0; j < N; j++) {
        ok = ok && finite_f(q[j]) && finite_f(qd[j]) && finite_f(tau[j]);
    }
    c->fb_bad = (uint8_t)!ok;
    if (!ok) { /* a bad reading never reaches the hold, the setpoint or the monitor's comparisons */
        return;
    }
    memcpy(c->fb_q, q, sizeof c->fb_q);
    memcpy(c->fb_qd, qd, sizeof c->fb_qd);
    memcpy(c->fb_tau, tau, sizeof c->fb_tau);
    c->have_feedback = 1u;
    if (!c->hold_set) { /* power-up: hold where the drives stand */
        (void)dp_core_set_hold(c, q);
    }
}

void dp_core_setpoint(const dp_core_t *c, float q[N], float qd[N])
{
    memcpy(q, c->set_q, sizeof c->set_q);
    memcpy(qd, c->set_qd, sizeof c->set_qd);
}

void dp_core_drive_faults(dp_core_t *c, uint16_t active) { c->drive_active = active & (DP_F_MOTOR | DP_F_UNDERVOLTAGE); }
uint16_t dp_core_faults(const dp_core_t *c) { return (uint16_t)(c->faults | (c->configured ? 0u : DP_F_NOT_CONFIGURED)); }
uint32_t dp_core_ticks(const dp_core_t *c) { return c->tick; }

uint32_t dp_core_next_due(const dp_core_t *c)
{
    uint32_t due = c->tick + 1000u;
    if (c->tel_on && (int32_t)(c->tel_next - due) < 0) {
        due = c->tel_next;
    }
    if (c->wd_on && !(c->faults & DP_F_WATCHDOG) && (int32_t)(c->wd_last + c->wd_after - due) < 0) {
        due = c->wd_last + c->wd_after;
    }
    return due;
}

int dp_core_config(const dp_core_t *c, float v_max[N], float a_max[N], float q_min[N], float q_max[N])
{
    if (!c->configured) {
        return 0;
    }
    memcpy(v_max, c->cfg_v_max, sizeof c->cfg_v_max);
    memcpy(a_max, c->cfg_a_max, sizeof c->cfg_a_max);
    memcpy(q_min, c->cfg_q_min, sizeof c->cfg_q_min);
    memcpy(q_max, c->cfg_q_max, sizeof c->cfg_q_max);
    return 1;
}
const dp_stats_t *dp_core_stats(const dp_core_t *c) { return &c->stats; }

size_t dp_core_sizeof(int what)
{
    switch (what) {
    case 0: return sizeof(dp_core_t);
    case 1: return sizeof(dp_options_t);
    case 2: return sizeof(dp_stats_t);
    case 3: return sizeof(dp_applied_t);
    default: return 0u;
    }
}

static int idle(const dp_core_t *c) { return !c->running && c->q_len == 0u; }

uint8_t dp_core_state(const dp_core_t *c)
{
    if (c->faults & DP_F_ESTOP) {
        return DP_ESTOPPED;
    }
    if (c->running && c->cur.is_stop) {
        return DP_STOPPING;
    }
    if (c->faults & DP_F_LATCHED) {
        return DP_FAULT;
    }
    return idle(c) ? DP_IDLE : DP_MOVING;
}

/* --- transmit ------------------------------------------------------------------------------------------- */
static uint16_t seq_next(uint16_t s) { return (uint16_t)(s + 1u) != 0u ? (uint16_t)(s + 1u) : 1u; }

static void send(dp_core_t *c, uint8_t type, const uint8_t *payload, size_t n)
{
    uint8_t frame[2u * (12u + 12u + 12u * N)];
    size_t len, k;
    c->tx_seq = seq_next(c->tx_seq);
    len = dp_frame_encode(type, c->tx_seq, payload, n, c->crc, frame);
    if (c->tx_len + len > DP_TX_CAP) {
        c->stats.tx_dropped++;
        return;
    }
    for (k = 0; k < len; k++) {
        c->tx[(c->tx_head + c->tx_len + k) % DP_TX_CAP] = frame[k];
    }
    c->tx_len += (uint32_t)len;
    c->stats.tx_frames++;
}

size_t dp_core_tx(dp_core_t *c, uint8_t *out, size_t cap)
{
    size_t n = c->tx_len < cap ? c->tx_len : cap, k;
    for (k = 0; k < n; k++) {
        out[k] = c->tx[(c->tx_head + k) % DP_TX_CAP];
    }
    c->tx_head = (uint32_t)((c->tx_head + n) % DP_TX_CAP);
    c->tx_len -= (uint32_t)n;
    return n;
}

static int host_row(uint8_t t)
{
    switch (t) {
    case DP_MSG_HANDSHAKE: return DP_H_HANDSHAKE;
    case DP_MSG_CONFIG: return DP_H_CONFIG;
    case DP_MSG_SEGMENT: return DP_H_SEGMENT;
    case DP_MSG_STOP: return DP_H_STOP;
    case DP_MSG_ESTOP: return DP_H_ESTOP;
    case DP_MSG_CLEAR: return DP_H_CLEAR;
    default: return DP_H_HEARTBEAT;
    }
}

static void ack(dp_core_t *c, uint16_t seq, uint8_t type)
{
    uint8_t p[4] = {(uint8_t)seq, (uint8_t)(seq >> 8), type, 0u};
    send(c, DP_MSG_ACK, p, 4u);
}

static void nack(dp_core_t *c, uint16_t seq, uint8_t type, uint8_t reason)
{
    uint8_t p[4] = {(uint8_t)seq, (uint8_t)(seq >> 8), type, reason};
    c->stats.nacks[host_row(type)][reason]++;
    send(c, DP_MSG_NACK, p, 4u);
}

static void put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}

static void put_f(uint8_t *p, float f)
{
    uint32_t u;
    memcpy(&u, &f, sizeof u);
    put_u32(p, u);
}

static void telemetry(dp_core_t *c)
{
    uint8_t p[12u + 12u * N];
    uint16_t bits = dp_core_faults(c);
    int j;
    put_u32(p, c->tick);
    p[4] = (uint8_t)c->last_applied;
    p[5] = (uint8_t)(c->last_applied >> 8);
    p[6] = (uint8_t)N;
    p[7] = (uint8_t)c->q_len;
    p[8] = (uint8_t)bits;
    p[9] = (uint8_t)(bits >> 8);
    p[10] = dp_core_state(c);
    p[11] = 0u;
    for (j = 0; j < N; j++) {
        put_f(p + 12 + 4 * j, c->fb_q[j]);
        put_f(p + 12 + 4 * (N + j), c->fb_qd[j]);
        put_f(p + 12 + 4 * (2 * N + j), c->fb_tau[j]);
    }
    c->stats.telemetry_sent++;
    send(c, DP_MSG_TELEMETRY, p, sizeof p);
}

/* --- motion ----------------------------------------------------------------------------------------------- */
static void refresh(dp_core_t *c)
{
    int j;
    if (c->running) {
        dp_sample(&c->cur, c->seg_k, c->set_q, c->set_qd);
    } else {
        for (j = 0; j < N; j++) {
            c->set_q[j] = ff_f(c->hold[j]);
            c->set_qd[j] = 0.0f;
        }
    }
    for (j = 0; j < N; j++) { /* the arm's range holds, whatever the arithmetic did */
        c->set_q[j] = servo_clip(c->set_q[j], j);
    }
}

/* Where a re-plan or a stop starts: the setpoint of this tick in float-float. */
static void plan_state(const dp_core_t *c, dp_ff q[N], dp_ff v[N])
{
    int j;
    if (c->running) {
        dp_sample_x(&c->cur, c->seg_k, q, v);
        return;
    }
    for (j = 0; j < N; j++) {
        q[j] = c->hold[j];
        v[j] = ff(0.0f);
    }
}

static void log_applied(dp_core_t *c, const dp_segment_t *s)
{
    dp_applied_t *a;
    if (c->ap_len == DP_APPLIED_LOG) {
        c->ap_head = (c->ap_head + 1u) % DP_APPLIED_LOG;
        c->ap_len--;
        c->stats.applied_dropped++;
    }
    a = &c->applied[(c->ap_head + c->ap_len) % DP_APPLIED_LOG];
    a->tick = c->tick;
    a->seq = s->seq;
    a->mode = s->mode;
    a->_pad = 0u;
    a->seg = *s;
    c->ap_len++;
    c->stats.applied++;
}

int dp_core_applied_pop(dp_core_t *c, dp_applied_t *out)
{
    if (c->ap_len == 0u) {
        return 0;
    }
    *out = c->applied[c->ap_head];
    c->ap_head = (c->ap_head + 1u) % DP_APPLIED_LOG;
    c->ap_len--;
    return 1;
}

/* The joint range in force: CONFIG's, held inside the arm's (mcu._limits). */
static void limits(const dp_core_t *c, dp_ff lo[N], dp_ff hi[N])
{
    int j;
    for (j = 0; j < N; j++) {
        if (c->configured) {
            lo[j] = dp_clip(ff(c->cfg_q_min[j]), arm_lo(j), arm_hi(j));
            hi[j] = dp_clip(ff(c->cfg_q_max[j]), lo[j], arm_hi(j));
        } else {
            lo[j] = arm_lo(j);
            hi[j] = arm_hi(j);
        }
    }
}

static void fault_seen(dp_core_t *c, uint16_t bits)
{
    int b;
    for (b = 0; b < 9; b++) {
        if (bits & (1u << b)) {
            c->stats.faults_seen[b]++;
        }
    }
}

static void internal_fault(dp_core_t *c);

/* Brake from whatever the setpoint does (trapezoid.brake: never refused, stays in range). */
static void stop(dp_core_t *c, float decel)
{
    dp_ff lo[N], hi[N], q0[N], v0[N], a[N];
    int j, moving = 0;
    dp_plan_t p;
    c->q_len = 0u;
    if ((c->faults & DP_F_ESTOP) && decel < c->opt.estop_decel && c->stop_live) {
        return; /* already braking harder for the e-stop */
    }
    limits(c, lo, hi);
    plan_state(c, q0, v0);
    for (j = 0; j < N; j++) {
        q0[j] = dp_clip(q0[j], lo[j], hi[j]);
        a[j] = ff_mulf(c->run_a_max[j], decel);
        moving = moving || v0[j].hi != 0.0f;
    }
    if (!moving) {
        c->running = 0u;
        c->stop_live = 0u;
        memcpy(c->hold, q0, sizeof c->hold);
        refresh(c);
        return;
    }
    dp_brake(&p, q0, v0, a, lo, hi);
    if (dp_plan_store(&p, &c->cur, 1) != 0) { /* cannot happen for finite input: hold, fault */
        c->running = 0u;
        c->stop_live = 0u;
        for (j = 0; j < N; j++) {
            q0[j] = ff(c->have_feedback ? c->fb_q[j] : c->set_q[j]);
        }
        hold_at(c, q0);
        refresh(c);
        if (!(c->faults & DP_F_INTERNAL)) {
            fault_seen(c, DP_F_INTERNAL);
        }
        c->faults |= DP_F_INTERNAL;
        c->stats.events[DP_EV_INTERNAL_ERROR]++;
        return;
    }
    c->cur.seq = 0u;
    c->cur.mode = 0u;
    memcpy(c->cur.target, c->cur.q1, sizeof c->cur.target);
    c->running = 1u;
    c->seg_k = 0u;
    c->stop_live = 1u;
    refresh(c);
}

static void internal_fault(dp_core_t *c)
{
    c->stats.events[DP_EV_INTERNAL_ERROR]++;
    if (!(c->faults & DP_F_INTERNAL)) {
        fault_seen(c, DP_F_INTERNAL);
    }
    c->faults |= DP_F_INTERNAL;
    stop(c, 1.0f);
}

static void raise_fault(dp_core_t *c, uint16_t bits)
{
    fault_seen(c, bits);
    c->faults |= bits;
    stop(c, 1.0f);
}

static void advance(dp_core_t *c)
{
    if (c->running) {
        c->seg_k++;
        if (c->seg_k >= c->cur.n_ticks) {
            memcpy(c->hold, c->cur.x_q1, sizeof c->hold);
            if (c->q_len) {
                c->cur = c->queue[c->q_head];
                c->q_head = (c->q_head + 1u) % DP_QUEUE_MAX;
                c->q_len--;
                c->seg_k = 0u;
                c->last_applied = c->cur.seq;
                log_applied(c, &c->cur);
            } else {
                c->running = 0u;
                c->stop_live = 0u;
            }
        }
    }
    refresh(c);
}

static void monitor(dp_core_t *c)
{
    uint16_t bits = 0u;
    int j, at_limit = 0;
    if (!c->have_feedback && !c->fb_bad) {
        return;
    }
    for (j = 0; j < N && c->have_feedback; j++) {
        float q = c->fb_q[j], e = q - c->set_q[j];
        if (q < c->mon_lo[j] || q > c->mon_hi[j]) {
            bits |= DP_F_POSITION_LIMIT;
        }
        if (e > c->opt.tracking_limit[j] || -e > c->opt.tracking_limit[j]) {
            bits |= DP_F_TRACKING;
        }
        at_limit = at_limit || c->fb_tau[j] >= DP_TORQUE_AT_LIMIT[j] || -c->fb_tau[j] >= DP_TORQUE_AT_LIMIT[j];
    }
    if (at_limit) {
        c->torque_ticks++;
        if (c->torque_ticks >= c->torque_after) {
            bits |= DP_F_OVER_TORQUE;
        }
    } else {
        c->torque_ticks = 0u;
    }
    bits |= c->drive_active | (c->fb_bad ? DP_F_MOTOR : 0u);
    bits &= (uint16_t)~c->faults;
    if (bits) {
        raise_fault(c, bits);
    }
}

/* --- frames ------------------------------------------------------------------------------------------------- */
static int seq_newer(uint16_t a, uint16_t b)
{
    uint16_t d = (uint16_t)(a - b);
    return d > 0u && d < 0x8000u;
}

static void handshake(dp_core_t *c, const dp_msg_t *m)
{
    uint8_t p[12];
    dp_ff x;
    float frac;
    uint32_t fl;
    c->stats.events[DP_EV_HANDSHAKE]++;
    if (m->u8a != DP_PROTOCOL_VERSION) {
        nack(c, m->seq, m->type, DP_R_BAD_VERSION);
        return;
    }
    if (m->u8b != N) {
        nack(c, m->seq, m->type, DP_R_BAD_JOINT_COUNT);
        return;
    }
    stop(c, 1.0f);
    c->newest_valid = 0u;
    c->configured = 0u;
    c->faults &= (uint16_t)~DP_F_WATCHDOG;
    c->last_applied = 0u;
    c->hb_period = m->f[1];
    /* telemetry period in whole ticks, rounded half to even (Python's round) */
    x = ff_two_prod(m->f[2], 1000.0f);
    fl = (uint32_t)x.hi;
    frac = x.hi - (float)fl - 0.5f; /* exact */
    if (frac > 0.0f || (frac == 0.0f && (x.lo > 0.0f || (x.lo == 0.0f && (fl & 1u))))) {
        fl++;
    }
    c->tel_ticks = fl > 1u ? fl : 1u;
    c->tel_next = c->tick + c->tel_ticks;
    c->tel_on = 1u;
    c->session = 1u;
    c->wd_on = 1u;
    c->wd_last = c->tick;
    /* the watchdog trips on the first tick past misses x heartbeat_period */
    x = ff_mulf(ff_two_prod(c->opt.watchdog_misses, m->f[1]), 1000.0f);
    fl = x.hi < 4.0e9f ? (uint32_t)x.hi : 4000000000u;
    if ((float)fl == x.hi && x.lo < 0.0f) {
        fl--;
    }
    c->wd_after = fl + 1u;
    p[0] = DP_PROTOCOL_VERSION;
    p[1] = N;
    p[2] = (uint8_t)m->seq;
    p[3] = (uint8_t)(m->seq >> 8);
    put_f(p + 4, 0.001f);
    put_u32(p + 8, c->opt.firmware);
    send(c, DP_MSG_HANDSHAKE_ACK, p, sizeof p);
}

static void configure(dp_core_t *c, const dp_msg_t *m)
{
    const float *v = m->arr, *a = m->arr + m->n, *lo = m->arr + 2 * m->n, *hi = m->arr + 3 * m->n;
    int j, ok = 1, inside = 1;
    if (!c->session) {
        nack(c, m->seq, m->type, DP_R_NOT_READY);
        return;
    }
    if (m->n != N) {
        nack(c, m->seq, m->type, DP_R_BAD_JOINT_COUNT);
        return;
    }
    for (j = 0; j < N; j++) {
        ok = ok && v[j] <= DP_CFG_V_MAX[j] && a[j] <= DP_CFG_A_MAX[j] && lo[j] >= DP_CFG_Q_MIN[j] &&
             hi[j] <= DP_CFG_Q_MAX[j];
    }
    if (!ok) {
        nack(c, m->seq, m->type, DP_R_BAD_VALUE);
        return;
    }
    if (!idle(c)) {
        nack(c, m->seq, m->type, DP_R_NOT_AT_REST);
        return;
    }
    for (j = 0; j < N; j++) {
        dp_ff q = c->hold[j], atol = {DP_POS_ATOL_HI, DP_POS_ATOL_LO};
        inside = inside && !ff_lt(q, ff_sub(ff(lo[j]), atol)) && !ff_gt(q, ff_add(ff(hi[j]), atol));
    }
    if (!inside) {
        nack(c, m->seq, m->type, DP_R_LIMIT);
        return;
    }
    c->configured = 1u;
    memcpy(c->cfg_v_max, v, sizeof c->cfg_v_max);
    memcpy(c->cfg_a_max, a, sizeof c->cfg_a_max);
    memcpy(c->cfg_q_min, lo, sizeof c->cfg_q_min);
    memcpy(c->cfg_q_max, hi, sizeof c->cfg_q_max);
    for (j = 0; j < N; j++) {
        c->run_a_max[j] = ff(a[j]);
    }
    ack(c, m->seq, m->type);
}

static void clear(dp_core_t *c, const dp_msg_t *m)
{
    int j, out = 0;
    c->stats.events[DP_EV_CLEAR]++;
    for (j = 0; j < N; j++) {
        out = out || c->fb_q[j] < c->mon_lo[j] || c->fb_q[j] > c->mon_hi[j];
    }
    if (out || c->drive_active || c->fb_bad) {
        nack(c, m->seq, DP_MSG_CLEAR, DP_R_FAULT_ACTIVE);
        return;
    }
    c->faults &= (uint16_t)~DP_F_LATCHED;
    c->torque_ticks = 0u;
    ack(c, m->seq, DP_MSG_CLEAR);
}

static int segment_refusal(const dp_core_t *c, const dp_msg_t *m, const dp_ff lo[N], const dp_ff hi[N])
{
    dp_ff atol = {DP_POS_ATOL_HI, DP_POS_ATOL_LO};
    int j;
    if (m->n != N) {
        return DP_R_BAD_JOINT_COUNT;
    }
    if (!c->session || !c->configured) {
        return DP_R_NOT_READY;
    }
    if (c->faults & DP_F_ESTOP) {
        return DP_R_ESTOP_LATCHED;
    }
    if (c->faults & DP_F_LATCHED) {
        return DP_R_FAULT_ACTIVE;
    }
    if (m->seq == 0u) {
        return DP_R_BAD_VALUE;
    }
    if (c->newest_valid && !seq_newer(m->seq, c->newest)) {
        return DP_R_STALE_SEQ;
    }
    for (j = 0; j < N; j++) {
        dp_ff q1 = ff(m->arr[j]);
        if (ff_lt(ff_sub(q1, lo[j]), ff_neg(atol)) || ff_gt(ff_sub(q1, hi[j]), atol)) {
            return DP_R_LIMIT;
        }
    }
    if (m->u8b == 1u && !idle(c) && c->q_len >= c->opt.queue_size) {
        return DP_R_QUEUE_FULL;
    }
    return 0;
}

static void segment(dp_core_t *c, const dp_msg_t *m)
{
    dp_ff lo[N], hi[N], q0[N], v0[N], q1[N];
    int j, queued, reason;
    dp_plan_t p;
    dp_segment_t s;
    limits(c, lo, hi);
    reason = segment_refusal(c, m, lo, hi);
    if (reason) {
        nack(c, m->seq, DP_MSG_SEGMENT, (uint8_t)reason);
        return;
    }
    queued = m->u8b == 1u && !idle(c);
    if (!queued) {
        plan_state(c, q0, v0); /* from the setpoint of this tick */
    }
    for (j = 0; j < N; j++) {
        if (queued) { /* from rest at the end of the queue */
            q0[j] = c->q_len ? c->queue[(c->q_head + c->q_len - 1u) % DP_QUEUE_MAX].x_q1[j] : c->cur.x_q1[j];
            v0[j] = ff(0.0f);
        }
        q0[j] = dp_clip(q0[j], lo[j], hi[j]);
        v0[j] = dp_clip(v0[j], ff(-c->cfg_v_max[j]), ff(c->cfg_v_max[j]));
        q1[j] = dp_clip(ff(m->arr[j]), lo[j], hi[j]);
    }
    dp_plan(&p, q0, v0, q1, c->cfg_v_max, c->cfg_a_max);
    if (dp_plan_violates(&p, c->cfg_q_min, c->cfg_q_max, c->cfg_v_max, c->cfg_a_max)) {
        nack(c, m->seq, DP_MSG_SEGMENT, DP_R_LIMIT);
        return;
    }
    if (dp_plan_store(&p, &s, 0) != 0) {
        internal_fault(c);
        return;
    }
    s.seq = m->seq;
    s.mode = m->u8b;
    memcpy(s.target, m->arr, sizeof s.target);
    c->newest = m->seq;
    c->newest_valid = 1u;
    if (queued) {
        c->queue[(c->q_head + c->q_len) % DP_QUEUE_MAX] = s;
        c->q_len++;
        return;
    }
    c->q_len = 0u;
    c->cur = s;
    c->running = 1u;
    c->seg_k = 0u;
    c->stop_live = 0u;
    c->last_applied = m->seq;
    log_applied(c, &c->cur);
    refresh(c);
}

static void handle(dp_core_t *c, const dp_msg_t *m, int status)
{
    if (status == DP_RX_BAD_VALUE) {
        if (HOST_TYPE(m->type)) {
            nack(c, m->seq, m->type, DP_R_BAD_VALUE);
        }
        return;
    }
    if (!HOST_TYPE(m->type)) {
        c->stats.events[DP_EV_UNEXPECTED]++;
        return;
    }
    if (c->session) {
        c->wd_last = c->tick;
    }
    switch (m->type) {
    case DP_MSG_HANDSHAKE: handshake(c, m); break;
    case DP_MSG_CONFIG: configure(c, m); break;
    case DP_MSG_SEGMENT: segment(c, m); break;
    case DP_MSG_STOP:
        c->stats.events[DP_EV_STOP]++;
        stop(c, 1.0f);
        ack(c, m->seq, m->type);
        break;
    case DP_MSG_ESTOP:
        c->stats.events[DP_EV_ESTOP]++;
        if (!(c->faults & DP_F_ESTOP)) {
            fault_seen(c, DP_F_ESTOP);
        }
        c->faults |= DP_F_ESTOP;
        stop(c, c->opt.estop_decel);
        ack(c, m->seq, m->type);
        break;
    case DP_MSG_CLEAR: clear(c, m); break;
    default: c->stats.events[DP_EV_HEARTBEAT]++; break;
    }
}

/* --- the receive buffer ------------------------------------------------------------------------------------ */
static uint8_t st_get(const dp_core_t *c, uint32_t off) { return c->store[off % DP_RX_STORE]; }
static void st_set(dp_core_t *c, uint32_t off, uint8_t b) { c->store[off % DP_RX_STORE] = b; }
static uint32_t st_len16(const dp_core_t *c, uint32_t off)
{
    return (uint32_t)st_get(c, off + 1u) | (uint32_t)st_get(c, off + 2u) << 8;
}
static uint32_t rec_size(const dp_core_t *c, uint32_t off)
{
    uint8_t k = st_get(c, off);
    return 3u + ((k & 7u) == REC_DATA ? st_len16(c, off) + ((k >> 4) ? 4u : 0u) : 0u);
}

/* Take the oldest record (one empty chunk of a run); its counted bytes. An urgent one goes to *keep. */
static uint32_t pop_oldest(dp_core_t *c, dp_urgent_t *urgent)
{
    uint32_t off = c->st_head, bytes, len = st_len16(c, off), k;
    uint8_t kind = st_get(c, off);
    urgent->kind = 0u;
    if ((kind & 7u) == REC_EMPTY && len > 1u) {
        st_set(c, off + 1u, (uint8_t)(len - 1u));
        st_set(c, off + 2u, (uint8_t)((len - 1u) >> 8));
        return 1u;
    }
    bytes = (kind & 7u) == REC_DATA ? len + 1u : ((kind & 7u) == REC_EMPTY ? 1u : len);
    if ((kind & 7u) == REC_DATA && (kind >> 4)) {
        urgent->kind = (uint8_t)(kind >> 4);
        urgent->len = (uint8_t)len;
        for (k = 0; k < len; k++) {
            urgent->data[k] = st_get(c, off + 3u + k);
        }
        urgent->stamp = 0u;
        for (k = 0; k < 4u; k++) {
            urgent->stamp |= (uint32_t)st_get(c, off + 3u + len + k) << (8u * k);
        }
    }
    k = rec_size(c, off);
    c->st_head = (off + k) % DP_RX_STORE;
    c->st_used -= k;
    c->st_records--;
    return bytes;
}

/* The oldest bytes go until the buffer fits (wire.Wire._evict): a STOP or ESTOP is kept, the newest
 * of each kind, in front of the rest, oldest first. all: every record goes (a chunk past the buffer). */
static void evict(dp_core_t *c, int all)
{
    dp_urgent_t keep[2], u;
    uint32_t n_keep = 0u, i;
    while ((all || c->rx_bytes > c->opt.rx_buffer) && (c->n_front || c->st_records)) {
        uint32_t bytes;
        if (c->n_front) {
            u = c->front[0];
            c->front[0] = c->front[1];
            c->n_front--;
            bytes = (uint32_t)u.len + 1u;
        } else {
            bytes = pop_oldest(c, &u);
            if (!u.kind) {
                c->stats.rx_overflow_bytes += bytes;
            }
        }
        c->rx_bytes -= bytes;
        if (u.kind) {
            for (i = 0; i < n_keep && keep[i].kind != u.kind; i++) {
            }
            keep[i] = u;
            n_keep = i == n_keep ? n_keep + 1u : n_keep;
        }
    }
    if (n_keep) {
        dp_urgent_t rest = c->front[0];
        uint32_t n_rest = c->n_front;
        /* Python: sorted(kept, by arrival, newest first) then appendleft each: oldest in front, and
         * between equal arrival times the later-kept kind in front */
        if (n_keep == 2u && !(keep[1].stamp > keep[0].stamp)) {
            u = keep[0];
            keep[0] = keep[1];
            keep[1] = u;
        }
        for (i = 0; i < n_keep; i++) {
            c->front[i] = keep[i];
            c->rx_bytes += (uint32_t)keep[i].len + 1u;
        }
        if (n_rest) {
            c->front[n_keep] = rest; /* at most 2 in front (one of each kind) */
        }
        c->n_front = n_keep + n_rest;
    }
}

static void enqueue(dp_core_t *c, int kind, uint32_t len, int urgent)
{
    uint32_t bytes = kind == REC_DATA ? len + 1u : (kind == REC_EMPTY ? 1u : len), off, k;
    if (bytes > c->opt.rx_buffer) { /* never fits: everything before it goes, then it */
        evict(c, 1);
        c->stats.rx_overflow_bytes += bytes;
        return;
    }
    if (kind == REC_EMPTY && c->st_records && (st_get(c, c->st_last) & 7u) == REC_EMPTY &&
        st_len16(c, c->st_last) < 0xFFFFu) {
        uint32_t n = st_len16(c, c->st_last) + 1u;
        st_set(c, c->st_last + 1u, (uint8_t)n);
        st_set(c, c->st_last + 2u, (uint8_t)(n >> 8));
    } else {
        uint32_t need = 3u + (kind == REC_DATA ? len + (urgent ? 4u : 0u) : 0u);
        while (c->st_used + need > DP_RX_STORE && c->st_records) { /* cannot happen: stored < 2.4 x counted */
            dp_urgent_t u;
            uint32_t gone = pop_oldest(c, &u);
            c->rx_bytes -= gone;
            c->stats.rx_overflow_bytes += gone;
        }
        off = (c->st_head + c->st_used) % DP_RX_STORE;
        st_set(c, off, (uint8_t)(kind | (urgent << 4)));
        st_set(c, off + 1u, (uint8_t)(kind == REC_EMPTY ? 1u : len));
        st_set(c, off + 2u, (uint8_t)((kind == REC_EMPTY ? 1u : len) >> 8));
        if (kind == REC_DATA) {
            for (k = 0; k < len; k++) {
                st_set(c, off + 3u + k, c->part[k]);
            }
            if (urgent) {
                for (k = 0; k < 4u; k++) {
                    st_set(c, off + 3u + len + k, (uint8_t)(c->tick >> (8u * k)));
                }
            }
        }
        c->st_last = off;
        c->st_used += rec_size(c, off);
        c->st_records++;
    }
    c->rx_bytes += bytes;
    if (c->rx_bytes > c->opt.rx_buffer) {
        evict(c, 0);
    }
}

void dp_core_rx(dp_core_t *c, const uint8_t *bytes, size_t n)
{
    size_t i;
    c->stats.rx_bytes += (uint32_t)n;
    for (i = 0; i < n; i++) {
        uint8_t b = bytes[i];
        if (b != 0u) {
            if (c->part_len < DP_MAX_ENCODED) {
                c->part[c->part_len] = b;
            }
            if (c->part_len < 0xFFFFFFF0u) {
                c->part_len++;
            }
            continue;
        }
        if (c->part_len == 0u) {
            enqueue(c, REC_EMPTY, 1u, 0);
        } else if (c->part_len <= DP_MAX_ENCODED) {
            enqueue(c, REC_DATA, c->part_len, dp_frame_urgent(c->part, c->part_len, c->crc));
        } else {
            enqueue(c, REC_OVERLONG, c->part_len + 1u, 0);
        }
        c->part_len = 0u;
    }
    if (c->part_len > 4u * DP_MAX_ENCODED) { /* garbage without a delimiter: passed on, and dropped */
        enqueue(c, REC_OVERLONG, c->part_len, 0);
        c->part_len = 0u;
    }
}

/* One chunk of the pass: decode, check, handle (skip_segments: a stop comes later in this pass). */
static void serve_chunk(dp_core_t *c, const uint8_t *chunk, uint32_t len, int skip_segments)
{
    dp_msg_t m;
    long n;
    int status;
    if (chunk != c->dec) {
        memcpy(c->dec, chunk, len);
    }
    n = dp_cobs_decode(c->dec, len, c->dec); /* in place: the output never overtakes the input */
    if (n < 0) {
        c->stats.rx[DP_RX_COBS_ERROR]++;
        return;
    }
    status = dp_frame_parse(c->dec, (size_t)n, c->crc, &m, c->scratch);
    c->stats.rx[status]++;
    if (status != DP_RX_FRAMES && status != DP_RX_BAD_VALUE) {
        return;
    }
    if (status == DP_RX_FRAMES && m.type == DP_MSG_SEGMENT && skip_segments) {
        c->stats.events[DP_EV_SUPERSEDED]++; /* a stop behind it in the same pass wins */
        return;
    }
    handle(c, &m, status);
}

static void serve(dp_core_t *c)
{
    uint32_t n_items = c->n_front + c->st_records, i, off, last_urgent = 0u, has_urgent = 0u, idx = 0u;
    uint32_t n_front = c->n_front;
    /* where the last STOP/ESTOP of this pass stands */
    for (i = 0; i < n_front; i++) {
        has_urgent = 1u;
        last_urgent = i;
    }
    off = c->st_head;
    for (i = n_front; i < n_items; i++) {
        uint8_t k = st_get(c, off);
        if ((k & 7u) == REC_DATA && (k >> 4)) {
            has_urgent = 1u;
            last_urgent = i;
        }
        off += rec_size(c, off);
    }
    for (i = 0; i < n_front; i++, idx++) {
        dp_urgent_t u = c->front[0];
        c->front[0] = c->front[1];
        c->n_front--;
        c->rx_bytes -= (uint32_t)u.len + 1u;
        memcpy(c->dec, u.data, u.len);
        serve_chunk(c, c->dec, u.len, 0);
    }
    for (i = n_front; i < n_items; i++, idx++) {
        uint32_t at = c->st_head, len = st_len16(c, at), k;
        uint8_t kind = st_get(c, at) & 7u;
        if (kind == REC_DATA) {
            for (k = 0; k < len; k++) {
                c->dec[k] = st_get(c, at + 3u + k);
            }
            c->rx_bytes -= len + 1u;
        } else if (kind == REC_EMPTY) {
            c->rx_bytes -= len;
        } else {
            c->rx_bytes -= len;
            c->stats.rx[DP_RX_OVERFLOW]++;
        }
        k = rec_size(c, at);
        c->st_head = (at + k) % DP_RX_STORE;
        c->st_used -= k;
        c->st_records--;
        if (kind == REC_DATA) {
            serve_chunk(c, c->dec, len, has_urgent && idx < last_urgent);
        }
    }
}

/* --- the tick --------------------------------------------------------------------------------------------- */
void dp_core_tick(dp_core_t *c)
{
    /* 1. the watchdog's deadline fell before this tick: stop from where the setpoint stands */
    if (c->wd_on && !(c->faults & DP_F_WATCHDOG) && (uint32_t)(c->tick + 1u - c->wd_last) >= c->wd_after) {
        if (idle(c)) {
            c->stats.events[DP_EV_WATCHDOG_AT_REST]++;
        }
        c->stats.events[DP_EV_WATCHDOG]++;
        raise_fault(c, DP_F_WATCHDOG);
    }
    /* 2. the segment clock */
    c->tick++;
    advance(c);
    /* 3. the drives */
    monitor(c);
    /* 4. telemetry */
    if (c->tel_on && (int32_t)(c->tick - c->tel_next) >= 0) {
        telemetry(c);
        c->tel_next += c->tel_ticks;
    }
    /* 5. the frames of this pass */
    serve(c);
}
