"""The firmware's copy of the arm's constants (core/dp_params.h) is params.py's and the emulator's
tolerances, value by value: C cannot import them, so this test is what keeps the copy honest."""

import re
from pathlib import Path

import numpy as np

from envs.robot import params as P
from policies.deploy.emulator.config import LIMIT_RTOL, POS_ATOL

HEADER = Path(__file__).resolve().parents[3] / "policies" / "deploy" / "firmware" / "core" / "dp_params.h"
F32 = np.float32


def _printed() -> dict[str, np.ndarray]:
    text = HEADER.read_text()
    found = re.findall(r"static const float (DP_\w+)\[DP_N_JOINTS\] = \{([^}]*)\};", text)
    return {name: np.array([float(v.strip().rstrip("f")) for v in body.split(",")]) for name, body in found}


def _arrays() -> dict[str, np.ndarray]:
    """The values the C compiler makes of the header: each decimal to its nearest float32."""
    return {name: v.astype(F32).astype(float) for name, v in _printed().items()}


def _defines() -> dict[str, float]:
    found = re.findall(r"#define (DP_\w+) ([-0-9.e]+f?)", HEADER.read_text())
    return {n: float(F32(float(v.rstrip("f")))) for n, v in found}


def _within_one_ulp(got: np.ndarray, want: np.ndarray) -> bool:
    want32 = want.astype(F32)
    return bool(np.all(np.abs(got - want) <= np.spacing(np.abs(want32)).astype(float)))


def test_every_array_names_one_float32_per_joint_and_is_checked_below():
    printed = _printed()
    assert len(printed) == 15 and all(v.shape == (6,) for v in printed.values())
    for name, v in printed.items():  # the decimal is within half a float32 step of the value it names
        assert np.all(np.abs(v - v.astype(F32)) <= np.spacing(np.abs(v.astype(F32))) / 2), name


def test_the_joint_range_is_rounded_inward_and_split_exactly():
    a = _arrays()
    lo, hi = a["DP_ARM_LO"], a["DP_ARM_HI"]
    assert np.all(lo >= P.JOINT_LOWER) and np.all(hi <= P.JOINT_UPPER)  # inside the float64 range
    assert np.all(np.nextafter(lo.astype(F32), F32(-np.inf)) < P.JOINT_LOWER)  # and the nearest float32 inside
    assert np.all(np.nextafter(hi.astype(F32), F32(np.inf)) > P.JOINT_UPPER)
    np.testing.assert_allclose(a["DP_ARM_LO_HI"] + a["DP_ARM_LO_LO"], P.JOINT_LOWER, rtol=0, atol=1e-14)
    np.testing.assert_allclose(a["DP_ARM_HI_HI"] + a["DP_ARM_HI_LO"], P.JOINT_UPPER, rtol=0, atol=1e-14)


def test_limits_pose_and_config_bounds_follow_params():
    a = _arrays()
    assert np.array_equal(a["DP_ARM_V_MAX"], P.V_MAX.astype(F32).astype(float))
    assert np.array_equal(a["DP_ARM_A_MAX"], P.A_MAX.astype(F32).astype(float))
    np.testing.assert_allclose(a["DP_ARM_A_MAX"] + a["DP_ARM_A_MAX_LO"], P.A_MAX, rtol=0, atol=1e-15)
    assert _within_one_ulp(a["DP_CFG_V_MAX"], P.V_MAX * (1 + LIMIT_RTOL))  # checks.config_refusal's bounds
    assert _within_one_ulp(a["DP_CFG_A_MAX"], P.A_MAX * (1 + LIMIT_RTOL))
    assert _within_one_ulp(a["DP_CFG_Q_MIN"], P.JOINT_LOWER - POS_ATOL - 1e-6 * np.abs(P.JOINT_LOWER))
    assert _within_one_ulp(a["DP_CFG_Q_MAX"], P.JOINT_UPPER + POS_ATOL + 1e-6 * np.abs(P.JOINT_UPPER))
    assert _within_one_ulp(a["DP_TORQUE_AT_LIMIT"], P.TORQUE_LIMIT * (1 - 1e-6))
    q = a["DP_Q_PRE_PICK"]
    assert np.all((q >= a["DP_ARM_LO"]) & (q <= a["DP_ARM_HI"])) and _within_one_ulp(q, P.Q_PRE_PICK)


def test_the_tolerances_are_the_emulators():
    d = _defines()
    assert abs(d["DP_POS_ATOL_HI"] + d["DP_POS_ATOL_LO"] - POS_ATOL) < 1e-20
    assert d["DP_LIMIT_RTOL"] == float(F32(LIMIT_RTOL))
