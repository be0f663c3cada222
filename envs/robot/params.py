"""Constants of the paper's arm (Lou et al., Agriculture 2024, 14, 2095), in SI units.

Every number taken from the paper names its table, equation or section. Numbers the paper does not
give (servo gains, torque limits, velocity limits) are marked ASSUMED or FITTED and explained in
docs/model.md. Degrees and millimetres are converted here, once.
"""

from __future__ import annotations

import numpy as np

DEG = np.pi / 180.0
MM = 1e-3

N_JOINTS = 6
JOINT_NAMES = ("j1", "j2", "j3", "j4", "j5", "j6")
#: J2 is the prismatic lift (Sec. 3.1); all others are revolute.
PRISMATIC = np.array([False, True, False, False, False, False])

# --- Table 1: link lengths -------------------------------------------------------------------
L11 = 114 * MM  # Table 1, Link 2 (l11)
L12 = 130 * MM  # Table 1, Link 3 (l12)
L2 = 412 * MM  # Table 1, Link 4 (l2), upper arm: J4 -> J5
L31 = 168 * MM  # Table 1, Link 5 (l31), forearm: J5 -> J6 flange
L32 = 332 * MM  # Table 1, Link 6 (l32), end effector: J6 flange -> TCP
L3 = L31 + L32  # Eq. 10 uses l3 = l31 + l32: J5 axis -> TCP
#: Eq. 6 offset of the J4 axis from the J1 axis. Table 1 gives l11 + l12 = 244 mm, but the Table 3
#: pre-picking and placement rows both need 272 mm (x = -(l1 + l3) = -0.772 m and
#: x = -(l1 + l2 cos 15 deg) = -0.670 m); docs/model.md has the derivation.
L1 = 272 * MM
#: Eq. 5-8 height d1 of the J3/J6 axis line above the base frame at J2 = 0. Table 3's pre-picking
#: row (z = dd + l2 = 0.792 m at dd = 0.38 m) gives d1 = 0.
D1 = 0.0

# --- Table 1: joint ranges (J1..J6) ----------------------------------------------------------
JOINT_LOWER = np.array([-180 * DEG, 70 * MM, -180 * DEG, -90 * DEG, -144 * DEG, -180 * DEG])
JOINT_UPPER = np.array([180 * DEG, 650 * MM, 180 * DEG, 90 * DEG, 144 * DEG, 180 * DEG])

# --- Table 2: masses [kg] and inertia tensors [kg m^2] of links 1..6 ---------------------------
LINK_MASS = np.array([10.0, 3.0, 1.4, 2.5, 0.7, 0.9])
LINK_INERTIA_TABLE2 = np.array(
    [
        [[1.237, -1.916e-6, -0.235], [-1.916e-6, 1.292, 6.181e-6], [-0.235, 6.181e-6, 0.066]],
        [[2.054, -2.972e-5, -9.087e-3], [-2.972e-5, 2.060, 4.851e-4], [-9.087e-3, 4.851e-4, 1.848e-2]],
        [[0.963, 2.038e-3, 0.198], [2.038e-3, 1.005, 8.797e-3], [0.198, 8.797e-3, 4.354e-2]],
        [[1.439, -5.295e-3, 0.843], [-5.295e-3, 1.970, -8.160e-3], [0.843, -8.160e-3, 0.536]],
        [[0.505, -2.283e-3, 0.439], [-2.283e-3, 0.889, -2.648e-3], [0.439, -2.648e-3, 0.386]],
        [[0.710, -3.829e-3, 0.782], [-3.829e-3, 1.582, -3.461e-3], [0.782, -3.461e-3, 0.875]],
    ]
)

# --- Table 3: key poses [J1 rad, J2 m, J3..J6 rad] and their Cartesian TCP positions [m] -------
Q_PRE_PICK = np.array([0.0, 0.38, 0.0, 90 * DEG, -90 * DEG, 0.0])
Q_PICK = np.array([0.0, 0.38, 35 * DEG, 45 * DEG, -45 * DEG, 45 * DEG])
Q_PLACE = np.array([0.0, 0.38, 0.0, 15 * DEG, -105 * DEG, 45 * DEG])
P_PRE_PICK = np.array([-0.772, 0.0, 0.792])
P_PICK = np.array([-1.062, 0.192, 0.655])
#: Table 3 prints z = +0.0137 m. The two rows above fix l1, l2, l3 and d1 exactly, and with them the
#: placement pose lies at z = dd + l2 sin 15 deg - l3 = -0.0134 m: the printed sign is a typo
#: (docs/model.md). The literal value is kept here; the corrected one is P_PLACE_SIGN_FIXED.
P_PLACE = np.array([-0.670, 0.0, 0.0137])
P_PLACE_SIGN_FIXED = np.array([-0.670, 0.0, -0.0137])

# --- Sec. 2.1 / 6.1: the orchard and the base ------------------------------------------------
BASE_HEIGHT = 0.58  # Sec. 6.1: base (z = 0 of the base frame) 580 mm above the ground
CABLE_HEIGHT = 1.5  # Sec. 2.1: steel cable carrying the branches, about 1.5 m above ground
FRUIT_HEIGHT_MIN = 0.3  # Sec. 2.1: fruit grow between 0.3 m ...
FRUIT_HEIGHT_MAX = 1.5  # ... and 1.5 m above ground
ROW_SPACING_MIN = 2.0  # Sec. 2.1: row spacing 2-3 m
ROW_SPACING_MAX = 3.0
#: Sec. 6.5: about 75 % of the field's fruit unobstructed, 25 % obstructed by stems.
FIELD_OBSTRUCTED_FRACTION = 0.25

# --- Sec. 6.1: workspace the paper reports (base frame, z = 0 at the base) --------------------
PAPER_WORKSPACE_MM = {"x": (-1100.0, 1100.0), "y": (-1100.0, 1100.0), "z": (-700.0, 1600.0)}
PAPER_WORKSPACE_SAMPLES = 10_000  # Sec. 5.2.1, Eq. 20: N = 10,000

# --- Sec. 6.2-6.5: the paper's measured results (test data for the reproductions) --------------
PAPER_J4_PEAK_TORQUE_PLANNED = (10.14, 12.57, 16.85)  # Sec. 6.3, stages p1, p2, p3 [N m]
PAPER_J4_PEAK_TORQUE_UNPLANNED = (12.31, 15.69, 22.13)  # Sec. 7 (Sec. 6.3 prints 12.51 for p1)
PAPER_J3_MEAN_POWER = (4.3, 11.4)  # Sec. 6.2, planned vs unplanned [W]
PAPER_J4_P1_UNPLANNED_SEC63 = 12.51  # Sec. 6.3 prints 12.51 where Sec. 7 and the abstract print 12.31
PAPER_J4_J5_MEAN_POWER_UNPLANNED = (41.4, 20.9)  # Sec. 6.2 [W]
PAPER_J6_MEAN_POWER = 2.5  # Sec. 6.2, both modes [W]
PAPER_ID_ERROR = (-0.48, -2.76, -1.25, -0.42)  # Sec. 6.4, J3..J6 max abs torque error [N m]
PAPER_ID_ERROR_TIME = (3.96, 0.36, 3.59, 0.0)  # Sec. 6.4, when it occurs in p3 [s]
PAPER_STAGE_TIME_PLANNED = (3.3, 4.0, 4.3)  # Sec. 6.3, J4 operation time p1, p2, p3 [s]
PAPER_STAGE_TIME_UNPLANNED = (2.0, 1.6, 3.0)  # Sec. 6.3 [s]
PAPER_FIELD_SUCCESS = 53 / 80  # Sec. 6.5: 53 of 80 fruit, 66.25 %
PAPER_FIELD_TIME_PER_FRUIT = 42.4  # Sec. 6.5 [s]
PAPER_FAIL_OBSTRUCTED = 0.225  # Sec. 6.5: end effector could not reach (fruit obstructed)
PAPER_FAIL_STEM_HIDDEN = 0.1125  # Sec. 6.5: stem hidden, positioning failed

# --- Motion law limits (Sec. 5.2.2 gives the law, not the numbers) ----------------------------
#: FITTED to the planned stage times of Sec. 6.3 (3.3 / 4.0 / 4.3 s for the largest joint moves of
#: 45 / 60 / 75 deg): v = 30 deg/s, a = 16 deg/s^2 give 3.35 / 3.88 / 4.38 s (45 deg is a triangle
#: profile, 2 sqrt(D/a); the others D/v + v/a). The times pin a far better than v (docs/model.md).
#: J2 (lift) is ASSUMED: 0.1 m/s, 0.1 m/s^2.
V_MAX = np.array([30 * DEG, 0.10, 30 * DEG, 30 * DEG, 30 * DEG, 30 * DEG])
A_MAX = np.array([16 * DEG, 0.10, 16 * DEG, 16 * DEG, 16 * DEG, 16 * DEG])
#: ASSUMED speed limit of the HCA motors' own position mode, used by the non-trajectory (step)
#: comparison: the paper's unplanned stages moved J4 45 / 60 / 75 deg in 2.0 / 1.6 / 3.0 s (Sec. 6.3).
MOTOR_SPEED = np.array([40 * DEG, 0.15, 40 * DEG, 40 * DEG, 40 * DEG, 40 * DEG])
#: Lower controller tick (STM32F407 control loop), ASSUMED 1 kHz.
CONTROL_TICK = 1e-3

# --- Actuators (HCA series motors, Sec. 5.1; ratings not given: ASSUMED) ----------------------
#: Peak torque [N m] (J2: force [N]); J4 above the paper's 22.13 N m unplanned peak.
TORQUE_LIMIT = np.array([40.0, 400.0, 25.0, 60.0, 40.0, 10.0])
#: Position-servo stiffness [N m/rad] (J2: [N/m]) and damping [N m s/rad].
SERVO_KP = np.array([400.0, 20000.0, 300.0, 600.0, 300.0, 60.0])
SERVO_KV = np.array([40.0, 1500.0, 25.0, 50.0, 20.0, 3.0])
#: Reflected rotor inertia behind each gearbox [kg m^2] (J2: [kg]).
ARMATURE = np.array([0.05, 1.0, 0.02, 0.05, 0.02, 0.005])

GRAVITY = 9.81
