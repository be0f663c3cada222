/* The lower controller's firmware core: docs/protocol.md (version 2) in portable C99.
 *
 * COBS framing, CRC-32/MPEG-2 (software table, or the chip's CRC unit through a hook), the receiver's
 * frame checks in the order and with the counters of the Python emulator (policies/deploy/emulator),
 * the MCU state machine (handshake, config, newest-wins segments planned from the core's own
 * setpoint, queue, stop, latched e-stop, watchdog, fault bits, NACK reasons), the trapezoid motion law
 * of envs/robot/trapezoid.py sampled at the 1 kHz tick, and telemetry.
 *
 * No HAL, no allocation, fixed buffers; float32 arithmetic as the Cortex-M4F's FPU does it (the
 * planner's durations and limit decisions use pairs of floats, "float-float", so that they are the
 * float64 law's: see dp_ff.h). Time is ticks: one call of dp_core_tick per millisecond.
 *
 * Calling contract: one context calls everything (the board's 1 kHz SysTick handler does): each
 * tick, the received bytes (dp_core_rx), the drives' feedback (dp_core_feedback), dp_core_tick,
 * the servo setpoint (dp_core_setpoint) and the bytes to send (dp_core_tx). Nothing here is
 * reentrant. The struct is large (about 45 KB: receive buffer, queue): allocate it statically. */
#ifndef DP_CORE_H
#define DP_CORE_H

#include <stddef.h>
#include <stdint.h>

#define DP_N_JOINTS 6

typedef uint32_t (*dp_crc_fn)(const uint8_t *data, size_t n); /* CRC-32/MPEG-2 of data */
typedef struct dp_core dp_core_t; /* full definition below: fixed size, statically allocatable */

void dp_core_init(dp_core_t *c, dp_crc_fn crc);                 /* crc NULL: the software table */
void dp_core_rx(dp_core_t *c, const uint8_t *bytes, size_t n);  /* bytes from the UART */
void dp_core_tick(dp_core_t *c); /* every 1 ms: serve frames, sample the segment, watchdog, telemetry */
size_t dp_core_tx(dp_core_t *c, uint8_t *out, size_t cap);      /* bytes to send now (drains the tx buffer) */
void dp_core_feedback(dp_core_t *c, const float q[DP_N_JOINTS], const float qd[DP_N_JOINTS],
                      const float tau[DP_N_JOINTS]); /* the motors' measured state */
void dp_core_setpoint(const dp_core_t *c, float q[DP_N_JOINTS],
                      float qd[DP_N_JOINTS]); /* what the servos should follow now */

/* --- constants ------------------------------------------------------------------------------------ */
#define DP_PROTOCOL_VERSION 2u
#define DP_CORE_TICK_HZ 1000u     /* the controller tick: 1 ms */
#define DP_MAX_JOINTS 16u         /* joint counts a frame may carry (check 8) */
#define DP_MAX_PAYLOAD 1024u
#define DP_MAX_BODY (8u + DP_MAX_PAYLOAD + 4u)               /* header + payload + CRC */
#define DP_MAX_ENCODED (DP_MAX_BODY + DP_MAX_BODY / 254u + 1u) /* 1041: COBS form without delimiter */
#define DP_RX_CAP 4096u           /* receive buffer [bytes]: the oldest are dropped past it */
#define DP_RX_STORE (3u * DP_RX_CAP + 2u * DP_MAX_ENCODED) /* record storage behind DP_RX_CAP bytes */
#define DP_TX_CAP 8192u           /* transmit buffer [bytes]: every reply to a full receive buffer fits */
#define DP_QUEUE_MAX 16u          /* QUEUED segments the core can hold (options.queue_size <= this) */
#define DP_APPLIED_LOG 8u         /* started segments kept for dp_core_applied_pop */

/* Message types (docs/protocol.md, section 5). */
enum {
    DP_MSG_HANDSHAKE = 0x01, DP_MSG_HANDSHAKE_ACK = 0x02, DP_MSG_CONFIG = 0x03, DP_MSG_SEGMENT = 0x10,
    DP_MSG_STOP = 0x11, DP_MSG_ESTOP = 0x12, DP_MSG_CLEAR = 0x13, DP_MSG_HEARTBEAT = 0x20,
    DP_MSG_TELEMETRY = 0x21, DP_MSG_ACK = 0x30, DP_MSG_NACK = 0x31
};
/* TELEMETRY.state */
enum { DP_IDLE = 0, DP_MOVING = 1, DP_STOPPING = 2, DP_ESTOPPED = 3, DP_FAULT = 4 };
/* Fault bits (section 6) */
enum {
    DP_F_ESTOP = 1u << 0, DP_F_WATCHDOG = 1u << 1, DP_F_POSITION_LIMIT = 1u << 2, DP_F_OVER_TORQUE = 1u << 3,
    DP_F_MOTOR = 1u << 4, DP_F_UNDERVOLTAGE = 1u << 5, DP_F_TRACKING = 1u << 6, DP_F_NOT_CONFIGURED = 1u << 7,
    DP_F_INTERNAL = 1u << 8
};
#define DP_F_DRIVE (DP_F_POSITION_LIMIT | DP_F_OVER_TORQUE | DP_F_TRACKING | DP_F_MOTOR | DP_F_UNDERVOLTAGE)
#define DP_F_LATCHED (DP_F_ESTOP | DP_F_WATCHDOG | DP_F_INTERNAL | DP_F_DRIVE)
/* NACK reasons */
enum {
    DP_R_BAD_VERSION = 1, DP_R_BAD_JOINT_COUNT = 2, DP_R_NOT_READY = 3, DP_R_LIMIT = 4, DP_R_QUEUE_FULL = 5,
    DP_R_STALE_SEQ = 6, DP_R_ESTOP_LATCHED = 7, DP_R_FAULT_ACTIVE = 8, DP_R_BAD_VALUE = 9, DP_R_NOT_AT_REST = 11
};
/* Receiver counters: the keys of protocol.Decoder.stats, in this order in dp_stats_t.rx[]. */
enum {
    DP_RX_FRAMES, DP_RX_COBS_ERROR, DP_RX_TOO_SHORT, DP_RX_CRC_ERROR, DP_RX_BAD_VERSION, DP_RX_BAD_HEADER,
    DP_RX_UNKNOWN_TYPE, DP_RX_BAD_LENGTH, DP_RX_BAD_VALUE, DP_RX_OVERFLOW, DP_RX_N
};
/* Events (the emulator's `events` keys), in dp_stats_t.events[]. */
enum {
    DP_EV_HANDSHAKE, DP_EV_STOP, DP_EV_ESTOP, DP_EV_CLEAR, DP_EV_HEARTBEAT, DP_EV_UNEXPECTED, DP_EV_WATCHDOG,
    DP_EV_WATCHDOG_AT_REST, DP_EV_SUPERSEDED, DP_EV_INTERNAL_ERROR, DP_EV_N
};
/* Host message types in dp_stats_t.nacks[][] (row index). */
enum { DP_H_HANDSHAKE, DP_H_CONFIG, DP_H_SEGMENT, DP_H_STOP, DP_H_ESTOP, DP_H_CLEAR, DP_H_HEARTBEAT, DP_H_N };

/* --- options ---------------------------------------------------------------------------------------- */
typedef struct {
    uint32_t firmware;                    /* HANDSHAKE_ACK.firmware, free format */
    uint32_t rx_buffer;                   /* receive buffer [bytes], 2 * DP_MAX_ENCODED .. DP_RX_CAP */
    uint32_t queue_size;                  /* QUEUED places, 1 .. DP_QUEUE_MAX (protocol: at least 4) */
    float estop_decel;                    /* ESTOP braking as a multiple of a_max (>= 1) */
    float watchdog_misses;                /* heartbeat periods of silence before the watchdog stops */
    float tracking_limit[DP_N_JOINTS];    /* |measured - setpoint| past this: fault TRACKING [rad; J2 m] */
    float limit_margin[DP_N_JOINTS];      /* measured past the arm's range by this: POSITION_LIMIT */
    float over_torque_time;               /* s at the torque limit before OVER_TORQUE */
} dp_options_t;

void dp_core_default_options(dp_options_t *o); /* the emulator's defaults (EmulatorConfig) */
int dp_core_set_options(dp_core_t *c, const dp_options_t *o); /* 0, or -1 (nothing changed) if invalid */

/* --- more of the core ------------------------------------------------------------------------------- */
/* The resting setpoint (at power-up: where the drives stand), clipped to the arm's range; only at
 * rest (returns -1 while a segment runs). Without it the first dp_core_feedback sets it. */
int dp_core_set_hold(dp_core_t *c, const float q[DP_N_JOINTS]);
/* The same, to a float-float position hi + lo (a binding that holds float64 positions). */
int dp_core_set_hold_ff(dp_core_t *c, const float hi[DP_N_JOINTS], const float lo[DP_N_JOINTS]);
/* Faults the drives report now (DP_F_MOTOR, DP_F_UNDERVOLTAGE): a new one latches and stops the arm;
 * CLEAR is refused (FAULT_ACTIVE) while one is reported. */
void dp_core_drive_faults(dp_core_t *c, uint16_t active);
uint8_t dp_core_state(const dp_core_t *c);   /* TELEMETRY.state now */
uint16_t dp_core_faults(const dp_core_t *c); /* TELEMETRY.fault_bits now (NOT_CONFIGURED included) */
uint32_t dp_core_ticks(const dp_core_t *c);  /* ticks since init */
/* The next tick on which the core sends or stops by itself (telemetry, the watchdog's trip); at most
 * 1000 ticks ahead. A loop that sleeps may sleep until then, or until bytes arrive. */
uint32_t dp_core_next_due(const dp_core_t *c);
/* The CONFIG in force (1), or none in this session (0, arrays untouched). */
int dp_core_config(const dp_core_t *c, float v_max[DP_N_JOINTS], float a_max[DP_N_JOINTS],
                   float q_min[DP_N_JOINTS], float q_max[DP_N_JOINTS]);
/* sizeof of dp_core_t (0), dp_options_t (1), dp_stats_t (2), dp_applied_t (3): for bindings. */
size_t dp_core_sizeof(int what);

/* CRC-32/MPEG-2 with the software table; COBS (what the Python `cobs` package does). */
uint32_t dp_crc32_mpeg2(const uint8_t *data, size_t n);
size_t dp_cobs_encode(const uint8_t *in, size_t n, uint8_t *out); /* out: n + n / 254 + 1 bytes */
/* Decoded length, or -1 where python-cobs raises DecodeError. out: n bytes. */
long dp_cobs_decode(const uint8_t *in, size_t n, uint8_t *out);

/* --- the state (internal: read it through the functions above) ------------------------------------- */
typedef struct {
    float hi, lo; /* a float-float value hi + lo (dp_ff.h) */
} dp_ff;

typedef struct {
    /* the segment as planned, in float-float: where a re-plan or a stop starts (the emulator's float64
     * state, to about 1e-14: the planner's whole ticks and limit checks decide as the emulator's) */
    dp_ff x_q0[DP_N_JOINTS], x_v0[DP_N_JOINTS], x_q1[DP_N_JOINTS], x_ta[DP_N_JOINTS], x_td[DP_N_JOINTS];
    dp_ff x_aa[DP_N_JOINTS], x_vc[DP_N_JOINTS], x_ad[DP_N_JOINTS];
    /* float32: what the servos follow, sampled every tick */
    float q0[DP_N_JOINTS], v0[DP_N_JOINTS], q1[DP_N_JOINTS];
    float t_acc[DP_N_JOINTS], t_dec[DP_N_JOINTS], a_acc[DP_N_JOINTS], v_cruise[DP_N_JOINTS], a_dec[DP_N_JOINTS];
    /* sampling: each phase from its nearer end (docs/protocol.md's law, without float32 drift) */
    float qa[DP_N_JOINTS];   /* position at t_acc, from the start */
    float qd[DP_N_JOINTS];   /* position at t_dec, from the end (q1 at rest at T) */
    float fa[DP_N_JOINTS], fd[DP_N_JOINTS];     /* t_acc, t_dec: whole ticks ka/kd plus fa/fd ticks */
    int32_t ka[DP_N_JOINTS], kd[DP_N_JOINTS];
    float target[DP_N_JOINTS]; /* the SEGMENT's q1 as it arrived (before it was held in the range) */
    uint32_t n_ticks; /* duration T in ticks */
    uint16_t seq;     /* the SEGMENT's seq (0: a stop) */
    uint8_t mode;     /* 0 IMMEDIATE, 1 QUEUED */
    uint8_t is_stop;
} dp_segment_t;

typedef struct {
    uint32_t tick;    /* tick it started on */
    uint16_t seq;
    uint8_t mode;     /* start mode of its SEGMENT */
    uint8_t _pad;
    dp_segment_t seg;
} dp_applied_t;
/* The oldest started segment not yet popped (1), or none (0); the log keeps the newest DP_APPLIED_LOG. */
int dp_core_applied_pop(dp_core_t *c, dp_applied_t *out);

typedef struct {
    uint32_t rx[DP_RX_N];                    /* receiver counters (protocol.Decoder.stats) */
    uint32_t rx_overflow_bytes;              /* dropped from the full receive buffer (oldest first) */
    uint32_t rx_bytes;
    uint32_t events[DP_EV_N];
    uint32_t nacks[DP_H_N][12];              /* NACKs sent by host type and reason */
    uint32_t faults_seen[9];                 /* times each fault bit was raised */
    uint32_t telemetry_sent;
    uint32_t tx_frames, tx_dropped;          /* frames queued, frames that did not fit */
    uint32_t applied;                        /* segments started */
    uint32_t applied_dropped;                /* started segments the log lost (not popped in time) */
} dp_stats_t;
const dp_stats_t *dp_core_stats(const dp_core_t *c);

typedef struct {
    uint8_t kind;     /* 1 STOP, 2 ESTOP */
    uint8_t len;
    uint8_t data[14];
    uint32_t stamp;   /* tick it arrived on */
} dp_urgent_t;

struct dp_core {
    dp_crc_fn crc;
    dp_options_t opt;
    dp_stats_t stats;
    /* receive: the chunk being assembled, then a FIFO of records (kept STOP/ESTOP frames in front) */
    uint32_t part_len;
    uint8_t part[DP_MAX_ENCODED];
    uint8_t store[DP_RX_STORE];
    uint32_t st_head, st_used, st_records, st_last; /* ring of records; st_last: offset of the newest */
    uint32_t rx_bytes;                               /* bytes held (front included), as counted */
    dp_urgent_t front[2];
    uint32_t n_front;
    uint8_t dec[DP_MAX_ENCODED];                     /* a decoded chunk */
    /* transmit */
    uint8_t tx[DP_TX_CAP];
    uint32_t tx_head, tx_len;
    uint16_t tx_seq;
    /* session */
    uint8_t session, configured, newest_valid, hold_set;
    uint16_t newest, last_applied;
    uint16_t faults, drive_active;
    float hb_period;
    uint32_t tel_ticks, tel_next;
    uint8_t tel_on, wd_on, have_feedback, stop_live;
    uint8_t fb_bad; /* the last feedback had a non-finite value: kept out, fault MOTOR until a finite one */
    uint32_t wd_last, wd_after;                      /* watchdog: last valid frame, ticks to a trip */
    float cfg_v_max[DP_N_JOINTS], cfg_a_max[DP_N_JOINTS], cfg_q_min[DP_N_JOINTS], cfg_q_max[DP_N_JOINTS];
    dp_ff run_a_max[DP_N_JOINTS];                    /* a_max the motion runs under (STOP brakes with it) */
    /* motion */
    uint32_t tick;
    dp_ff hold[DP_N_JOINTS];                         /* the resting setpoint */
    uint8_t running;                                 /* a segment runs (cur) */
    uint32_t seg_k;                                  /* ticks since cur started */
    dp_segment_t cur;
    dp_segment_t queue[DP_QUEUE_MAX];
    uint32_t q_head, q_len;
    float set_q[DP_N_JOINTS], set_qd[DP_N_JOINTS];   /* the setpoint of this tick */
    /* drives */
    float fb_q[DP_N_JOINTS], fb_qd[DP_N_JOINTS], fb_tau[DP_N_JOINTS];
    uint32_t torque_ticks;
    float mon_lo[DP_N_JOINTS], mon_hi[DP_N_JOINTS];  /* arm's range widened by limit_margin */
    uint32_t torque_after;                           /* ticks at the limit before OVER_TORQUE */
    /* started segments, for the emulator's log */
    dp_applied_t applied[DP_APPLIED_LOG];
    uint32_t ap_head, ap_len;
    /* scratch of one frame: its values (up to DP_MAX_JOINTS joints) */
    float scratch[4 * DP_MAX_JOINTS];
};

#endif /* DP_CORE_H */
