/* Float-float arithmetic: a value as the unevaluated sum hi + lo of two float32 (about 44 bits), with
 * only float32 +, -, *, / and sqrt (Knuth's two-sum; Dekker's split product, or one fused multiply-add
 * where the FPU has it): the results are the same bit for bit on any IEEE single-precision unit, the
 * F407's FPU and a PC's SSE alike, as long as the compiler does not contract a*b+c into an FMA by
 * itself (-std=c99 keeps -ffp-contract=off; no GNU mode's default, no -ffast-math).
 *
 * The planner uses it where float32 alone would decide differently from the float64 motion law: the
 * segment's whole number of ticks (a duration of 13875.0004 ticks rounds up to 13876, which float32,
 * resolving 0.001 tick there, cannot tell from 13875), the stretched cruise's root near a double root,
 * the limit checks at 1e-6, and the state a re-plan or a stop starts from (a brake 14 ticks after a
 * start from rest lasts exactly 14 ticks in float64; from a float32 setpoint, 14.000001 of them round
 * up to 15). What the servos follow is float32, sampled from the float32 copy of the segment. */
#ifndef DP_FF_H
#define DP_FF_H

#include <math.h>
#include <stdint.h>

#include "dp_core.h" /* dp_ff */

static inline dp_ff ff(float a)
{
    dp_ff r;
    r.hi = a;
    r.lo = 0.0f;
    return r;
}

static inline dp_ff ff_quick(float s, float e) /* |s| >= |e| */
{
    dp_ff r;
    r.hi = s + e;
    r.lo = e - (r.hi - s);
    return r;
}

static inline dp_ff ff_two_sum(float a, float b)
{
    dp_ff r;
    float bb;
    r.hi = a + b;
    bb = r.hi - a;
    r.lo = (a - (r.hi - bb)) + (b - bb);
    return r;
}

static inline void ff_split(float a, float *h, float *l)
{
    float t = 4097.0f * a;
    *h = t - (t - a);
    *l = a - *h;
}

/* a * b exactly, as hi + lo: with the FPU's fused multiply-add where it has one (the M4F's VFMA:
 * FP_FAST_FMAF), else Dekker's product of halves. Both give the exact error, so the same bits. */
static inline dp_ff ff_two_prod(float a, float b)
{
    dp_ff r;
    r.hi = a * b;
#if defined(FP_FAST_FMAF) || defined(__FP_FAST_FMAF)
    r.lo = fmaf(a, b, -r.hi);
#else
    {
        float ah, al, bh, bl;
        ff_split(a, &ah, &al);
        ff_split(b, &bh, &bl);
        r.lo = ((ah * bh - r.hi) + ah * bl + al * bh) + al * bl;
    }
#endif
    return r;
}

static inline dp_ff ff_add(dp_ff x, dp_ff y) /* error ~2^-45 (|x| + |y|): absolute, as float64's */
{
    dp_ff s = ff_two_sum(x.hi, y.hi);
    s.lo += x.lo + y.lo;
    return ff_quick(s.hi, s.lo);
}

static inline dp_ff ff_neg(dp_ff x)
{
    x.hi = -x.hi;
    x.lo = -x.lo;
    return x;
}

static inline dp_ff ff_sub(dp_ff x, dp_ff y) { return ff_add(x, ff_neg(y)); }

static inline dp_ff ff_mul(dp_ff x, dp_ff y)
{
    dp_ff p = ff_two_prod(x.hi, y.hi);
    p.lo += x.hi * y.lo + x.lo * y.hi;
    return ff_quick(p.hi, p.lo);
}

static inline dp_ff ff_mulf(dp_ff x, float y) { return ff_mul(x, ff(y)); }

static inline dp_ff ff_div(dp_ff x, dp_ff y)
{
    float q1 = x.hi / y.hi;
    dp_ff r = ff_sub(x, ff_mulf(y, q1));
    return ff_quick(q1, r.hi / y.hi);
}

static inline dp_ff ff_sqrt(dp_ff x) /* 0 for x <= 0 */
{
    float s;
    dp_ff e;
    if (!(x.hi > 0.0f)) {
        return ff(0.0f);
    }
    s = sqrtf(x.hi);
    e = ff_sub(x, ff_two_prod(s, s));
    return ff_quick(s, e.hi / (2.0f * s));
}

static inline int ff_lt(dp_ff a, dp_ff b) { return a.hi < b.hi || (a.hi == b.hi && a.lo < b.lo); }
static inline int ff_le(dp_ff a, dp_ff b) { return a.hi < b.hi || (a.hi == b.hi && a.lo <= b.lo); }
static inline int ff_gt(dp_ff a, dp_ff b) { return ff_lt(b, a); }
static inline int ff_ge(dp_ff a, dp_ff b) { return ff_le(b, a); }
static inline int ff_is0(dp_ff a) { return a.hi == 0.0f; }
static inline dp_ff ff_abs(dp_ff a) { return (a.hi < 0.0f || (a.hi == 0.0f && a.lo < 0.0f)) ? ff_neg(a) : a; }
static inline dp_ff ff_min(dp_ff a, dp_ff b) { return ff_lt(b, a) ? b : a; }
static inline dp_ff ff_max(dp_ff a, dp_ff b) { return ff_lt(a, b) ? b : a; }
static inline float ff_sign(dp_ff a) { return a.hi > 0.0f ? 1.0f : (a.hi < 0.0f ? -1.0f : 0.0f); }
static inline float ff_f(dp_ff a) { return a.hi + a.lo; } /* nearest float32 */
static inline int ff_finite(dp_ff a) { return a.hi - a.hi == 0.0f; }

/* An integer count as float-float (exact below 2^48). */
static inline dp_ff ff_from_u32(uint32_t n)
{
    uint32_t top = n & 0xFFFF0000u;
    return ff_two_sum((float)top, (float)(n - top));
}

#endif /* DP_FF_H */
