/* Ideal servo (QEMU, and a board without its motor bus yet): the measured state is the commanded
 * setpoint, torque 0. The real HCA motor bus replaces this file; see docs/firmware.md. */

#include "motors.h"

/* Where the emulated joints stand at power-on: inside every joint range of envs/robot/params.py
 * (J2, the lift, is prismatic with range 0.07..0.65 m, so 0 would be outside it). */
static const float home[DP_N_JOINTS] = {0.0f, 0.30f, 0.0f, 0.0f, 0.0f, 0.0f};

static float cmd_q[DP_N_JOINTS];
static float cmd_qd[DP_N_JOINTS];

void motors_init(void)
{
    for (int i = 0; i < DP_N_JOINTS; i++) {
        cmd_q[i] = home[i];
        cmd_qd[i] = 0.0f;
    }
}

void motors_read(float q[DP_N_JOINTS], float qd[DP_N_JOINTS], float tau[DP_N_JOINTS])
{
    for (int i = 0; i < DP_N_JOINTS; i++) {
        q[i] = cmd_q[i];
        qd[i] = cmd_qd[i];
        tau[i] = 0.0f;
    }
}

void motors_command(const float q[DP_N_JOINTS], const float qd[DP_N_JOINTS])
{
    for (int i = 0; i < DP_N_JOINTS; i++) {
        cmd_q[i] = q[i];
        cmd_qd[i] = qd[i];
    }
}

uint16_t motors_faults(void)
{
    return 0u;
}

void motors_hold(void)
{
    for (int i = 0; i < DP_N_JOINTS; i++) {
        cmd_qd[i] = 0.0f;
    }
}
