/* The arm's constants (envs/robot/params.py, Table 1 of the paper and the fitted limits) and the
 * protocol's tolerances, as the core compares them, written from params.py with NumPy: each bound is
 * the float32 that makes a float32 comparison decide as the emulator's float64 comparison does.
 * tests/policies/deploy/test_firmware_params.py derives every value again from params.py and the
 * emulator's tolerances: a change there fails it until this file follows. */
#ifndef DP_PARAMS_H
#define DP_PARAMS_H

#include "dp_core.h"

/* Joint range, rounded inward to float32: a setpoint clipped to it is inside the float64 range. */
static const float DP_ARM_LO[DP_N_JOINTS] = {-3.14159250f, 0.0700000003f, -3.14159250f,
                                             -1.57079625f, -2.51327395f, -3.14159250f};
static const float DP_ARM_HI[DP_N_JOINTS] = {3.14159250f, 0.649999976f, 3.14159250f,
                                             1.57079625f, 2.51327395f, 3.14159250f};
/* The float64 range as float-float (hi + lo): the measured-position monitor and CLEAR. */
static const float DP_ARM_LO_HI[DP_N_JOINTS] = {-3.14159274f, 0.0700000003f, -3.14159274f,
                                                -1.57079637f, -2.51327419f, -3.14159274f};
static const float DP_ARM_LO_LO[DP_N_JOINTS] = {8.74227766e-08f, -2.98023217e-10f, 8.74227766e-08f,
                                                4.37113883e-08f, 6.99382241e-08f, 8.74227766e-08f};
static const float DP_ARM_HI_HI[DP_N_JOINTS] = {3.14159274f, 0.649999976f, 3.14159274f,
                                                1.57079637f, 2.51327419f, 3.14159274f};
static const float DP_ARM_HI_LO[DP_N_JOINTS] = {-8.74227766e-08f, 2.38418583e-08f, -8.74227766e-08f,
                                                -4.37113883e-08f, -6.99382241e-08f, -8.74227766e-08f};
/* The drives' limits: nearest float32 (a stop before any CONFIG brakes with these). */
static const float DP_ARM_V_MAX[DP_N_JOINTS] = {0.52359879f, 0.100000001f, 0.52359879f,
                                                0.52359879f, 0.52359879f, 0.52359879f};
static const float DP_ARM_A_MAX[DP_N_JOINTS] = {0.279252678f, 0.100000001f, 0.279252678f,
                                                0.279252678f, 0.279252678f, 0.279252678f};
/* A_MAX minus its float32 above: the float-float acceleration a stop brakes with before any CONFIG. */
static const float DP_ARM_A_MAX_LO[DP_N_JOINTS] = {2.16319362e-09f, -1.49011614e-09f, 2.16319362e-09f,
                                                   2.16319362e-09f, 2.16319362e-09f, 2.16319362e-09f};
/* CONFIG is refused (BAD_VALUE) past these: v_max, a_max <= (1 + 1e-4) x the drives', q_min >=
 * lower - 1e-6 - 1e-6 |lower|, q_max <= upper + 1e-6 + 1e-6 |upper| (checks.config_refusal). */
static const float DP_CFG_V_MAX[DP_N_JOINTS] = {0.523651123f, 0.100009993f, 0.523651123f,
                                                0.523651123f, 0.523651123f, 0.523651123f};
static const float DP_CFG_A_MAX[DP_N_JOINTS] = {0.279280603f, 0.100009993f, 0.279280603f,
                                                0.279280603f, 0.279280603f, 0.279280603f};
static const float DP_CFG_Q_MIN[DP_N_JOINTS] = {-3.14159679f, 0.0699989349f, -3.14159679f,
                                                -1.57079887f, -2.51327753f, -3.14159679f};
static const float DP_CFG_Q_MAX[DP_N_JOINTS] = {3.14159679f, 0.650001645f, 3.14159679f,
                                                1.57079887f, 2.51327753f, 3.14159679f};
/* |tau| >= this is "at the torque limit" (TORQUE_LIMIT x (1 - 1e-6)). */
static const float DP_TORQUE_AT_LIMIT[DP_N_JOINTS] = {39.9999619f, 399.999603f, 24.9999752f,
                                                      59.9999428f, 39.9999619f, 9.99999046f};
/* The pre-picking pose (Table 3): the hold before the drives are read. */
static const float DP_Q_PRE_PICK[DP_N_JOINTS] = {0.0f, 0.379999995f, 0.0f, 1.57079625f, -1.57079625f, 0.0f};

/* Tolerances (docs/protocol.md): positions 1e-6 absolute, speeds and accelerations 1e-4 relative;
 * as float-float pairs. */
#define DP_POS_ATOL_HI 9.99999997e-07f
#define DP_POS_ATOL_LO 2.52475719e-15f
#define DP_LIMIT_RTOL 1e-4f
#define DP_TICK_TOL_HI 9.99999972e-10f /* a duration this many ticks above a whole tick is that tick */
#define DP_TICK_TOL_LO 2.82819314e-17f
#define DP_RATE_TOL 1e-4f              /* trapezoid._rate_along's tolerance */

#endif /* DP_PARAMS_H */
