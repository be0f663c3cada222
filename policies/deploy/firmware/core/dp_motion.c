/* The motion law of envs/robot/trapezoid.py (plan, brake, Segment.extent, checks.limit_violation),
 * operation for operation, in float-float (dp_ff.h); segments are stored and sampled in float32.
 *
 * Sampling (docs/protocol.md, SEGMENT): t comes from the integer tick count, never from a sum, and
 * each phase is evaluated from its nearer end: phase 1 from (q0, v0) forward, phase 3 backward from
 * q1 at rest at T (q1 + a_dec (T - t)^2 / 2, the law's own end condition), phase 2 from whichever of
 * its two ends is closer. The law is the same; the float32 error no longer grows with the distance
 * travelled, so it stays below 5e-7 rad over a full-range move (tests/policies/deploy/
 * test_firmware_core.py) instead of accumulating toward q1, and the setpoint is exactly q1 at T. */

#include "dp_internal.h"
#include "dp_params.h"

static const dp_ff TICK_TOL = {DP_TICK_TOL_HI, DP_TICK_TOL_LO};
static const dp_ff TINY_DIST = {9.99999972e-10f, 2.82819314e-17f}; /* 1e-9 of _rate_along */
static const dp_ff POS_ATOL = {DP_POS_ATOL_HI, DP_POS_ATOL_LO};
#define TINY 1e-30f /* stands for trapezoid's 1e-300 guards (below float32's range) */

static dp_ff ff_half(dp_ff x) { return ff_mulf(x, 0.5f); }

uint32_t dp_ticks_up(dp_ff t)
{
    dp_ff x = ff_sub(ff_mulf(t, 1000.0f), TICK_TOL);
    uint32_t fl, up;
    float rem;
    if (!(x.hi > 0.0f)) {
        return 1u;
    }
    if (!(x.hi < 4.0e9f)) {
        return 4000000000u;
    }
    fl = (uint32_t)x.hi;
    rem = x.hi - (float)fl;
    up = fl + ((rem > 0.0f || (rem == 0.0f && x.lo > 0.0f)) ? 1u : 0u);
    return up > 1u ? up : 1u;
}

static dp_ff ticks_s(uint32_t n) { return ff_div(ff_from_u32(n), ff(1000.0f)); }

/* --- from rest: the straight line (trapezoid._line_one) ---------------------------------------------- */
static void plan_line(dp_plan_t *p, const dp_ff dist[N], const float v_max[N], const float a_max[N])
{
    dp_ff scale = ff(0.0f), dn[N], kv = ff(0.0f), ka = ff(0.0f), rs, sq, ratio, t_min, ta, td;
    int j, triangle;
    for (j = 0; j < N; j++) {
        scale = ff_max(scale, ff_abs(dist[j]));
    }
    if (ff_is0(scale)) {
        p->n = 0u;
        p->T = ff(0.0f);
        for (j = 0; j < N; j++) {
            p->ta[j] = p->td[j] = p->aa[j] = p->vc[j] = p->ad[j] = ff(0.0f);
        }
        return;
    }
    for (j = 0; j < N; j++) {
        dp_ff ad;
        dn[j] = ff_div(dist[j], scale);
        ad = ff_abs(dn[j]);
        kv = ff_max(kv, ff_div(ad, ff(v_max[j])));
        ka = ff_max(ka, ff_div(ad, ff(a_max[j])));
    }
    rs = ff_sqrt(scale);
    sq = ff_mul(rs, ff_sqrt(ka));
    ratio = ff_div(ka, kv);
    triangle = ff_ge(ff_sqrt(ka), ff_mul(rs, kv));
    t_min = triangle ? ff_mulf(sq, 2.0f) : ff_add(ff_mul(scale, kv), ratio);
    p->n = dp_ticks_up(t_min);
    p->T = ticks_s(p->n);
    if (ff_le(p->T, t_min)) { /* not stretched: the root is double (triangle) or known */
        ta = triangle ? sq : ratio;
    } else {
        dp_ff sq2 = ff_mulf(sq, 2.0f);
        dp_ff disc = ff_sqrt(ff_mul(ff_max(ff_sub(p->T, sq2), ff(0.0f)), ff_add(p->T, sq2)));
        ta = ff_min(ff_mul(sq2, ff_div(sq, ff_add(p->T, disc))), ratio);
    }
    td = ff_max(ff_sub(p->T, ta), ta);
    for (j = 0; j < N; j++) {
        dp_ff a = ff_div(dn[j], ka);
        p->ta[j] = ta;
        p->td[j] = td;
        p->aa[j] = a;
        p->vc[j] = ff_mul(a, ta);
        p->ad[j] = ff_neg(a);
    }
}

/* --- from a moving state: every joint's own profile (trapezoid._moving) ------------------------------ */
static dp_ff moving_t_min(dp_ff d, dp_ff v, dp_ff v_max, dp_ff A)
{
    dp_ff stop = ff_div(ff_mul(v, ff_abs(v)), ff_mulf(A, 2.0f));
    float s = ff_sign(ff_sub(d, stop));
    dp_ff u0 = ff_mulf(v, s);
    dp_ff p2 = ff_add(ff_mul(A, ff_mulf(d, s)), ff_half(ff_mul(v, v)));
    dp_ff c_max = ff_min(v_max, ff_sqrt(p2));
    dp_ff c_safe = c_max.hi > 0.0f ? c_max : ff(1.0f);
    if (s == 0.0f) {
        return ff_div(ff_abs(v), A);
    }
    return ff_add(ff_div(ff_sub(c_max, u0), A), ff_div(p2, ff_mul(A, c_safe)));
}

static void plan_moving(int n, const dp_ff dist[], const dp_ff v0[], const dp_ff v_max[], const dp_ff a_max[],
                        uint32_t *n_ticks, dp_ff *T_out, dp_ff t_acc[], dp_ff t_dec[], dp_ff a_acc[], dp_ff vc[],
                        dp_ff a_dec[])
{
    dp_ff t_max = ff(-1.0f), T, t_mins[N];
    int j;
    for (j = 0; j < n; j++) {
        t_mins[j] = moving_t_min(dist[j], v0[j], v_max[j], a_max[j]);
        t_max = ff_max(t_max, t_mins[j]);
    }
    *n_ticks = dp_ticks_up(t_max);
    T = *T_out = ticks_s(*n_ticks);
    for (j = 0; j < n; j++) {
        dp_ff A = a_max[j], v = v0[j], d = dist[j];
        dp_ff stop = ff_div(ff_mul(v, ff_abs(v)), ff_mulf(A, 2.0f));
        dp_ff r = ff_sub(d, stop);
        float s = ff_sign(r);
        dp_ff u0 = ff_mulf(v, s);
        dp_ff p2 = ff_add(ff_mul(A, ff_mulf(d, s)), ff_half(ff_mul(v, v)));
        dp_ff c_max = ff_min(v_max[j], ff_sqrt(p2));
        dp_ff t_min = t_mins[j];
        dp_ff den = ff_sub(T, ff_div(u0, A));
        dp_ff c_brake = ff_div(ff_abs(r), den.hi > 0.0f ? den : ff(1.0f));
        int brake = u0.hi > 0.0f && den.hi > 0.0f && ff_le(c_brake, u0);
        dp_ff b = ff_add(u0, ff_mul(A, T));
        dp_ff disc = ff_sqrt(ff_max(ff_sub(ff_mul(b, b), ff_mulf(p2, 4.0f)), ff(0.0f)));
        dp_ff bd = ff_add(b, disc);
        dp_ff c_acc = ff_div(ff_mulf(p2, 2.0f), bd.hi > TINY ? bd : ff(TINY));
        dp_ff c = ff_ge(t_min, T) ? c_max : ff_min(brake ? c_brake : c_acc, c_max);
        vc[j] = s != 0.0f ? ff_mulf(c, s) : ff(0.0f);
        t_acc[j] = ff_div(ff_abs(ff_sub(vc[j], v)), A);
        t_dec[j] = ff_max(ff_sub(T, ff_div(ff_abs(vc[j]), A)), t_acc[j]);
        a_acc[j] = ff_mulf(A, ff_sign(ff_sub(vc[j], v)));
        a_dec[j] = ff_mulf(A, -ff_sign(vc[j]));
    }
}

/* --- moving along the line to q1 (trapezoid._rate_along, _along_line) -------------------------------- */
static int rate_along(const dp_ff dist[N], const dp_ff v0[N], dp_ff *rate)
{
    dp_ff total = ff(0.0f), tol;
    int j, count = 0;
    for (j = 0; j < N; j++) {
        if (ff_gt(ff_abs(dist[j]), TINY_DIST)) {
            total = ff_add(total, ff_div(v0[j], dist[j]));
            count++;
        } else if (v0[j].hi != 0.0f || dist[j].hi != 0.0f) {
            return 0;
        }
    }
    if (count == 0) {
        return 0;
    }
    *rate = ff_div(total, ff((float)count));
    if (!(rate->hi > 0.0f)) {
        return 0;
    }
    tol = ff_mulf(*rate, DP_RATE_TOL);
    for (j = 0; j < N; j++) {
        if (ff_gt(ff_abs(dist[j]), TINY_DIST) && ff_gt(ff_abs(ff_sub(ff_div(v0[j], dist[j]), *rate)), tol)) {
            return 0;
        }
    }
    return 1;
}

static void plan_along(dp_plan_t *p, const dp_ff dist[N], dp_ff rate, const float v_max[N], const float a_max[N])
{
    dp_ff v_line = ff(0.0f), a_line = ff(0.0f), one = ff(1.0f), ta, td, aa, vc, ad;
    int j, first = 1;
    for (j = 0; j < N; j++) {
        if (!ff_is0(dist[j])) {
            dp_ff ad_j = ff_abs(dist[j]);
            dp_ff v = ff_div(ff(v_max[j]), ad_j), a = ff_div(ff(a_max[j]), ad_j);
            v_line = first ? v : ff_min(v_line, v);
            a_line = first ? a : ff_min(a_line, a);
            first = 0;
        }
    }
    rate = ff_min(rate, v_line);
    plan_moving(1, &one, &rate, &v_line, &a_line, &p->n, &p->T, &ta, &td, &aa, &vc, &ad);
    for (j = 0; j < N; j++) {
        p->ta[j] = ta;
        p->td[j] = td;
        p->aa[j] = ff_mul(dist[j], aa);
        p->vc[j] = ff_mul(dist[j], vc);
        p->ad[j] = ff_mul(dist[j], ad);
        p->v0[j] = ff_mul(dist[j], rate);
    }
}

dp_ff dp_clip(dp_ff x, dp_ff lo, dp_ff hi) { return ff_lt(x, lo) ? lo : (ff_gt(x, hi) ? hi : x); }

void dp_plan(dp_plan_t *p, const dp_ff q0[N], const dp_ff v0[N], const dp_ff q1[N], const float v_max[N],
             const float a_max[N])
{
    dp_ff dist[N], rate;
    int j, still = 1;
    for (j = 0; j < N; j++) {
        p->q0[j] = q0[j];
        p->q1[j] = q1[j];
        p->v0[j] = dp_clip(v0[j], ff(-v_max[j]), ff(v_max[j]));
        dist[j] = ff_sub(q1[j], q0[j]);
        still = still && p->v0[j].hi == 0.0f;
    }
    if (still) {
        plan_line(p, dist, v_max, a_max);
        for (j = 0; j < N; j++) {
            p->v0[j] = ff(0.0f);
        }
    } else if (rate_along(dist, p->v0, &rate)) {
        plan_along(p, dist, rate, v_max, a_max);
    } else {
        dp_ff vm[N], am[N];
        for (j = 0; j < N; j++) {
            vm[j] = ff(v_max[j]);
            am[j] = ff(a_max[j]);
        }
        plan_moving(N, dist, p->v0, vm, am, &p->n, &p->T, p->ta, p->td, p->aa, p->vc, p->ad);
    }
}

/* --- a stop from any state (trapezoid.brake) ---------------------------------------------------------- */
void dp_brake(dp_plan_t *p, const dp_ff q0[N], const dp_ff v0[N], const dp_ff a[N], const dp_ff lo[N],
              const dp_ff hi[N])
{
    dp_ff acc[N], t_stop[N], t_max = ff(0.0f);
    int j, any = 0;
    for (j = 0; j < N; j++) {
        dp_ff q = dp_clip(q0[j], lo[j], hi[j]), v = v0[j];
        dp_ff room = v.hi > 0.0f ? ff_sub(hi[j], q) : ff_sub(q, lo[j]);
        int finite = 1;
        acc[j] = a[j];
        if (v.hi != 0.0f) {
            if (room.hi > 0.0f) {
                dp_ff need = ff_div(ff_mul(v, v), ff_mulf(room.hi > TINY ? room : ff(TINY), 2.0f));
                acc[j] = ff_max(acc[j], need);
            } else {
                finite = 0; /* at the limit, moving toward it: stop within one tick */
            }
            any = 1;
        }
        if (!finite) {
            acc[j] = ff_mulf(ff_abs(v), 1000.0f);
        }
        if (acc[j].hi < TINY) {
            acc[j] = ff(TINY);
        }
        p->q0[j] = q;
        p->v0[j] = v;
        t_stop[j] = ff_div(ff_abs(v), acc[j]);
        t_max = ff_max(t_max, t_stop[j]);
    }
    p->n = any ? dp_ticks_up(t_max) : 0u;
    p->T = ticks_s(p->n);
    for (j = 0; j < N; j++) {
        dp_ff aa = ff_mulf(acc[j], -ff_sign(p->v0[j]));
        dp_ff ts = t_stop[j];
        dp_ff q1 = ff_add(ff_add(p->q0[j], ff_mul(p->v0[j], ts)), ff_half(ff_mul(aa, ff_mul(ts, ts))));
        p->q1[j] = dp_clip(q1, lo[j], hi[j]);
        p->ta[j] = ts;
        p->td[j] = p->T;
        p->aa[j] = aa;
        p->vc[j] = ff(0.0f);
        p->ad[j] = ff(0.0f);
    }
}

/* --- checks.limit_violation on Segment.extent ---------------------------------------------------------- */
int dp_plan_violates(const dp_plan_t *p, const float q_min[N], const float q_max[N], const float v_max[N],
                     const float a_max[N])
{
    int j;
    for (j = 0; j < N; j++) {
        dp_ff q0 = p->q0[j], v0 = p->v0[j], aa = p->aa[j], ta = p->ta[j];
        dp_ff t_turn = ff(0.0f), pts[5], low, high;
        int k;
        if (!ff_is0(aa)) {
            t_turn = ff_neg(ff_div(v0, aa));
            t_turn = ff_max(ff_min(t_turn, ta), ff(0.0f));
        }
        pts[0] = q0;
        pts[1] = ff_add(ff_add(q0, ff_mul(v0, t_turn)), ff_half(ff_mul(aa, ff_mul(t_turn, t_turn))));
        pts[2] = ff_add(ff_add(q0, ff_mul(v0, ta)), ff_half(ff_mul(aa, ff_mul(ta, ta))));
        pts[3] = ff_add(pts[2], ff_mul(p->vc[j], ff_sub(p->td[j], ta)));
        pts[4] = p->q1[j];
        low = high = pts[0];
        for (k = 1; k < 5; k++) {
            low = ff_min(low, pts[k]);
            high = ff_max(high, pts[k]);
        }
        if (ff_lt(low, ff_sub(ff(q_min[j]), POS_ATOL)) || ff_gt(high, ff_add(ff(q_max[j]), POS_ATOL))) {
            return 1;
        }
    }
    for (j = 0; j < N; j++) {
        float vlim = v_max[j] * (1.0f + DP_LIMIT_RTOL), alim = a_max[j] * (1.0f + DP_LIMIT_RTOL);
        if (fabsf(ff_f(p->v0[j])) > vlim || fabsf(ff_f(p->vc[j])) > vlim || fabsf(ff_f(p->aa[j])) > alim ||
            fabsf(ff_f(p->ad[j])) > alim) {
            return 1;
        }
    }
    return 0;
}

/* --- the float32 segment --------------------------------------------------------------------------------- */
static void split_ticks(dp_ff t, int32_t *k, float *f)
{
    dp_ff x = ff_mulf(t, 1000.0f);
    int32_t w;
    float rem;
    if (!(x.hi > 0.0f)) {
        *k = 0;
        *f = 0.0f;
        return;
    }
    if (!(x.hi < 2.0e9f)) {
        *k = 2000000000;
        *f = 0.0f;
        return;
    }
    w = (int32_t)x.hi;
    rem = (x.hi - (float)w) + x.lo;
    if (rem < 0.0f) {
        w -= 1;
        rem += 1.0f;
    }
    *k = w;
    *f = rem;
}

static int finite_f(float x) { return x - x == 0.0f; }

int dp_plan_store(const dp_plan_t *p, dp_segment_t *s, int is_stop)
{
    int j, ok = 1;
    s->n_ticks = p->n;
    s->is_stop = (uint8_t)(is_stop != 0);
    for (j = 0; j < N; j++) {
        dp_ff r = ff_sub(p->T, p->td[j]);
        dp_ff qa = ff_add(p->q0[j], ff_mul(p->ta[j], ff_add(p->v0[j], ff_half(ff_mul(p->aa[j], p->ta[j])))));
        dp_ff qd = ff_add(p->q1[j], ff_half(ff_mul(p->ad[j], ff_mul(r, r))));
        s->x_q0[j] = p->q0[j];
        s->x_v0[j] = p->v0[j];
        s->x_q1[j] = p->q1[j];
        s->x_ta[j] = p->ta[j];
        s->x_td[j] = p->td[j];
        s->x_aa[j] = p->aa[j];
        s->x_vc[j] = p->vc[j];
        s->x_ad[j] = p->ad[j];
        s->q0[j] = ff_f(p->q0[j]);
        s->v0[j] = ff_f(p->v0[j]);
        s->q1[j] = ff_f(p->q1[j]);
        s->t_acc[j] = ff_f(p->ta[j]);
        s->t_dec[j] = ff_f(p->td[j]);
        s->a_acc[j] = ff_f(p->aa[j]);
        s->v_cruise[j] = ff_f(p->vc[j]);
        s->a_dec[j] = ff_f(p->ad[j]);
        s->qa[j] = ff_f(qa);
        s->qd[j] = is_stop ? s->q1[j] : ff_f(qd);
        split_ticks(p->ta[j], &s->ka[j], &s->fa[j]);
        split_ticks(p->td[j], &s->kd[j], &s->fd[j]);
        ok = ok && finite_f(s->v0[j]) && finite_f(s->t_acc[j]) && finite_f(s->t_dec[j]) && finite_f(s->a_acc[j]) &&
             finite_f(s->v_cruise[j]) && finite_f(s->a_dec[j]) && finite_f(s->qa[j]) && finite_f(s->qd[j]) &&
             finite_f(s->q1[j]);
    }
    return ok ? 0 : -1;
}

void dp_sample(const dp_segment_t *s, uint32_t k, float q[N], float qd[N])
{
    int j;
    float t;
    if (k >= s->n_ticks) {
        for (j = 0; j < N; j++) {
            q[j] = s->q1[j];
            qd[j] = 0.0f;
        }
        return;
    }
    t = (float)k / 1000.0f;
    for (j = 0; j < N; j++) {
        float d1 = (float)((int32_t)k - s->ka[j]) - s->fa[j]; /* ticks since t_acc (< 0: phase 1) */
        if (d1 < 0.0f) {
            q[j] = s->q0[j] + t * (s->v0[j] + (0.5f * s->a_acc[j]) * t);
            qd[j] = s->v0[j] + s->a_acc[j] * t;
        } else {
            float d3 = (float)(s->kd[j] - (int32_t)k) + s->fd[j]; /* ticks to t_dec (<= 0: phase 3) */
            if (d3 <= 0.0f) {
                float r = (float)(s->n_ticks - k) / 1000.0f;
                q[j] = s->q1[j] + (0.5f * s->a_dec[j]) * r * r;
                qd[j] = -s->a_dec[j] * r;
            } else if (d1 <= d3 && !s->is_stop) {
                q[j] = s->qa[j] + s->v_cruise[j] * (d1 / 1000.0f);
                qd[j] = s->v_cruise[j];
            } else {
                q[j] = s->qd[j] - s->v_cruise[j] * (d3 / 1000.0f);
                qd[j] = s->v_cruise[j];
            }
        }
    }
}

void dp_sample_x(const dp_segment_t *s, uint32_t k, dp_ff q[N], dp_ff qd[N])
{
    dp_ff t = ticks_s(k), zero = ff(0.0f);
    int j;
    for (j = 0; j < N; j++) {
        dp_ff tau1 = ff_min(t, s->x_ta[j]);
        dp_ff tau23 = ff_max(ff_sub(t, s->x_ta[j]), zero);
        dp_ff tau3 = ff_max(ff_sub(t, s->x_td[j]), zero);
        dp_ff v = ff_add(s->x_v0[j], ff_mul(ff_half(s->x_aa[j]), tau1));
        q[j] = ff_add(ff_add(ff_add(s->x_q0[j], ff_mul(tau1, v)), ff_mul(s->x_vc[j], tau23)),
                      ff_mul(ff_mul(ff_half(s->x_ad[j]), tau3), tau3));
        qd[j] = ff_add(ff_add(s->x_v0[j], ff_mul(s->x_aa[j], tau1)), ff_mul(s->x_ad[j], tau3));
    }
}
