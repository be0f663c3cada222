"""The pty tests of the emulator with the C firmware core as the MCU's brain (EmulatorConfig(firmware=
"c")): the same tests, the same host code, the C core answering instead of the Python state machine."""

from __future__ import annotations

import json
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
import pytest
import test_emulator as te
import test_safety as ts

from policies.deploy import protocol as p
from policies.deploy.emulator import Emulator

from rawhost import AWAY, RawHost, emulator_cli
from waiting import wait_for

#: pty tests that see the MCU only through its frames, telemetry, applied-segment log and report
PTY_TESTS = {
    "telemetry_stream_and_session": te.test_telemetry_stream_and_session,
    "segment_refusals": te.test_segment_refusals,
    "link_loss_stops_the_arm": te.test_link_loss_stops_the_arm_within_three_heartbeat_periods,
    "estop_latches_until_clear": te.test_estop_latches_until_clear,
    "fuzzed_stream_never_executes_an_invalid_command": te.test_fuzzed_stream_never_executes_an_invalid_command,
    **{
        f"stop_after_config_mid_motion[{how}]": partial(ts.test_stop_after_config_mid_motion_is_obeyed, how=how)
        for how in ("stop", "estop", "watchdog")
    },
    "config_mid_motion_is_refused": ts.test_config_mid_motion_is_refused_and_the_stop_stays_in_range,
    "small_steps_cannot_exceed_v_max": ts.test_a_stream_of_small_steps_cannot_exceed_v_max,
    "heartbeat_period_is_bounded": ts.test_handshake_heartbeat_period_is_bounded,
    "flood_is_dropped_oldest_first": ts.test_flood_is_dropped_oldest_first_and_stop_is_served,
    "seq_zero_is_refused": ts.test_segment_with_seq_zero_is_refused,
}
ONE_ARG = {"estop_latches_until_clear"}


@pytest.mark.parametrize("name", list(PTY_TESTS))
def test_pty_test_against_the_c_core(
    name: str, emulator: Callable[..., Emulator], host_factory: Callable[[str], RawHost]
) -> None:
    def c_emulator(**kw: object) -> Emulator:
        em = emulator(firmware="c", **kw)
        assert type(em).__name__ == "CoreEmulator"
        return em

    test = PTY_TESTS[name]
    test(*([c_emulator] if name in ONE_ARG else [c_emulator, host_factory]))


def test_deploy_check_with_the_c_core(tmp_path: Path) -> None:
    """eval.deploy_check --firmware c: the scripted policy through the C core, as through the Python MCU."""
    from eval.deploy_check import main

    out = tmp_path / "deploy_check"
    argv = ["--policy", "scripted", "--scenes", "2", "--firmware", "c", "--time-scale", "3", "--no-progress"]
    assert main([*argv, "--out", str(out)]) == 0
    res = json.loads(out.with_suffix(".json").read_text())
    assert res["firmware"] == "c" and res["scenes"] == 2 and not res["errors"]
    assert res["deployed"]["successes"] >= 1 and abs(res["env"]["successes"] - res["deployed"]["successes"]) <= 1
    assert all(r["deployed"]["segments_applied"] > 5 for r in res["per_scene"])
    assert "the C firmware core" in out.with_suffix(".md").read_text()


def test_cli_with_the_c_core(tmp_path: Path) -> None:
    """python -m policies.deploy.emulator --firmware c: a session, telemetry, the watchdog when the host
    leaves, and the run report from the core's counters."""

    def one_segment(host: RawHost) -> None:
        seq = host.send(p.SegmentCmd.to(np.asarray(host.latest().q, float) + 0.02 * AWAY))
        assert wait_for(lambda: host.latest().last_applied_seq == seq, timeout=5)
        assert wait_for(lambda: host.latest().state == p.McuState.IDLE, timeout=10)

    args = ["--scene-seed", "2", "--mix", "clear", "--time-scale", "2", "--firmware", "c"]
    rep, _, _ = emulator_cli(tmp_path / "run.json", args, one_segment)
    assert rep["config"]["firmware"] == "c" and rep["sessions"] == 1 and rep["segments"]["applied"] == 1
    assert rep["faults"]["seen"] == {"WATCHDOG": 1} and rep["events"]["watchdog_at_rest"] == 1
    assert rep["frames"]["frames"] >= 4 and rep["telemetry_sent"] > 3 and rep["frames"]["crc_error"] == 0
