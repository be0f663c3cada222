/* The seam to the drives. On the paper's arm the six HCA motors hang on a motor bus here (their
 * position/speed/torque feedback in, position commands out); under QEMU, and until that bus is
 * written, motors.c is an ideal servo: it reports back exactly the setpoint it was given. */
#ifndef DP_MOTORS_H
#define DP_MOTORS_H

#include "dp_core.h"

/* Power-on: bring up the bus; the drives' positions are readable afterwards. */
void motors_init(void);
/* Measured state of every joint (SI: rad, rad/s, N m; m, m/s, N for J2). */
void motors_read(float q[DP_N_JOINTS], float qd[DP_N_JOINTS], float tau[DP_N_JOINTS]);
/* Position command of this tick (the trapezoid setpoint and its velocity as feed-forward). */
void motors_command(const float q[DP_N_JOINTS], const float qd[DP_N_JOINTS]);
/* Faults the drives report now (DP_F_MOTOR, DP_F_UNDERVOLTAGE, ...; 0 when all are well). */
uint16_t motors_faults(void);
/* Fault: hold the last position (or disable the drives, as they require). Callable from any handler. */
void motors_hold(void);

#endif /* DP_MOTORS_H */
