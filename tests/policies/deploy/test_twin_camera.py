"""The living twin's camera and the host that reads it (issue 16, item 8, host side): for the same
seed the live host builds DragonFruitPick-v1's observation step by step (the live camera's ages and
the reset camera's followed fruit included) and sees the env's camera_target and seen_layout();
eval.deploy_check runs the living orchard scene by scene as the env does; a bad or stale live report
stops the arm before anything moves on it. Real MuJoCo, real emulator and adapter code; the pty
tests run the emulator's thread against the host over a real pty."""

from __future__ import annotations

import json
import re
from collections import deque
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401 - registers the ids
from envs.observation import CLEARANCE_GEOMS, CLEARANCE_MAX, OBS_DIM_LIVE, OBS_LAYOUT_LIVE, obs_slice
from eval.episodes import env_config
from policies.deploy import protocol as p
from policies.deploy.emulator import Emulator, EmulatorConfig
from policies.deploy.host import Adapter, AdapterConfig, AdapterError, CameraRefused, LiveFileTarget, LiveTarget
from policies.deploy.link import Link, TelemetrySample
from policies.deploy.live_report import ReportBox
from policies.registry import make_policy

from waiting import wait_for

RESET_CAMERA = "eval/worlds/living_reset_camera.yaml"
#: The clearances' distance solver (mj_geomDistance) is good to MuJoCo's opt.ccd_tolerance (1e-6 m):
#: round-off of the same geometry moves its witness points that much, and the unit direction between
#: them by that over the distance (measured: at most 6e-7 m times the direction's change).
CCD_TOL = 1e-6


class _NoWire:
    """Just enough of a Link for Adapter.step without a wire: segments are recorded, not sent."""

    tick, telemetry_period, url, error, on_telemetry = 1e-3, 0.02, "none://", None, None

    def __init__(self) -> None:
        self.stats = {"stop_sent": 0}
        self.nacks: deque = deque()
        self.decoder = p.Decoder()
        self.sent: list[np.ndarray] = []

    def send_segment(self, cmd: p.SegmentCmd) -> int:
        self.sent.append(np.asarray(cmd.q1, float))
        return len(self.sent)


class _Recording:
    """A policy that remembers the observations it was given."""

    def __init__(self, policy) -> None:
        self.policy, self.name, self.seen = policy, policy.name, []

    def reset(self, view) -> None:
        self.policy.reset(view)

    def act(self, obs: np.ndarray) -> np.ndarray:
        self.seen.append(obs.copy())
        return self.policy.act(obs)

    def stats(self) -> dict:
        return {}


def _telemetry(em: Emulator) -> TelemetrySample:
    """The twin's arm state as TELEMETRY carries it, but in float64 (the wire's float32 aside)."""
    return TelemetrySample(p.Telemetry(0, 0, 0, 0, p.McuState.IDLE, em.ctrl.q, em.ctrl.qd, np.zeros(6)), 0.0)


def _assert_same_observation(mine: np.ndarray, env_obs: np.ndarray, k: int) -> None:
    """Equal to float32 round-off (1e-6), the camera flags and branch ages exactly; a clearance's unit
    direction to twice the distance solver's tolerance over that clearance (CCD_TOL)."""
    tol = np.full(mine.shape, 1e-6)
    for g in CLEARANCE_GEOMS:
        sl = obs_slice(f"clearance_{g}", OBS_LAYOUT_LIVE)
        tol[sl.start + 1 : sl.stop] += 2 * CCD_TOL / max(env_obs[sl.start] * CLEARANCE_MAX, 1e-4)
    bad = np.flatnonzero(np.abs(mine - env_obs) > tol)
    assert len(bad) == 0, (k, bad, mine[bad], env_obs[bad])
    cam = obs_slice("camera", OBS_LAYOUT_LIVE)
    np.testing.assert_array_equal(mine[cam], env_obs[cam], err_msg=f"step {k}")
    if len(env_obs) == OBS_DIM_LIVE:
        ages = obs_slice("branch_age", OBS_LAYOUT_LIVE)
        np.testing.assert_array_equal(mine[ages], env_obs[ages], err_msg=f"step {k}")


@pytest.mark.parametrize("world, seed, steps", [("living", 14, 26), (RESET_CAMERA, 7, 30)])
def test_the_live_hosts_observation_is_the_envs(world: str, seed: int, steps: int) -> None:
    """The scripted policy on each side (env, and host adapter over the twin's live reports): each
    control step the host's observation, camera_target and seen_layout() are the env's, so both
    policies send the same joint targets (to the wire's float32). The twin's arm runs the env's float64
    targets by its own controller, so its state is the env's exactly (the wire is the pty tests'
    subject); seed 14 is an enclosed scene, pushed through, whose cladodes go unseen for up to 5
    steps, with dropouts; seed 7 a heavy one in the reset camera's world."""
    pick = env_config(None, world)
    env = gym.make("DragonFruitPick-v1", config=pick).unwrapped
    env_obs, _ = env.reset(seed=seed)
    env_policy = make_policy("scripted")
    env_policy.reset(env)
    em = Emulator(EmulatorConfig(scene_seed=seed, world=world, env_version="v1"))
    try:
        assert em.scene.bucket == env.scene.bucket
        host_policy = _Recording(make_policy("scripted"))
        link = _NoWire()
        ad = Adapter(link, host_policy, LiveTarget(em.reports, "twin"), AdapterConfig(pick=em.pick))
        ad.begin(_telemetry(em))
        em.begin(0.0)
        em.start_episode()  # as the first segment does
        ages_seen, dropouts = 0, 0
        for k in range(steps):
            ad.step(_telemetry(em))  # reads frame k, observes, acts, "sends"
            assert ad.info.frame == k and ad.counters["camera_late"] == 0
            _assert_same_observation(host_policy.seen[-1], env_obs, k)
            np.testing.assert_allclose(ad.camera_target.point, env.camera_target.point, rtol=0, atol=1e-9)
            np.testing.assert_allclose(ad.camera_target.q, env.camera_target.q, rtol=0, atol=1e-9)
            mine, theirs = ad.seen_layout(), env.seen_layout()
            assert len(mine.branches) == len(theirs.branches)
            for a, b in zip(mine.branches, theirs.branches):
                np.testing.assert_allclose(a.start, b.start, rtol=0, atol=1e-9)
                np.testing.assert_allclose(a.direction, b.direction, rtol=0, atol=1e-9)
            if ad.info.ages is not None:
                np.testing.assert_array_equal(ad.info.ages, env._memory.layout_ages())
                ages_seen = max(ages_seen, int(ad.info.ages.max(initial=0)))
            dropouts += ad.info.valid == 0
            env_obs, _, term, trunc, _ = env.step(env_policy.act(env_obs))
            # the same action: the host's target is the float32 one the wire carries
            np.testing.assert_allclose(ad.q_cmd, env.q_cmd, rtol=0, atol=1e-6)
            em.ctrl.command(env.q_cmd)  # float64, not the wire's float32: the twin's arm is the env's exactly
            em.poll((k + 1) * env.control_dt + 1e-9)
            assert not term or k == steps - 1
        assert em.camera.frame == steps and len(link.sent) == steps
        assert dropouts >= 1 and (ages_seen >= 3 or world == RESET_CAMERA), (dropouts, ages_seen)
        assert np.abs(env.data.qpos[env.handles.sway_qadr.ravel()]).max() > 1e-3  # the wind did sway them
    finally:
        em.stop()


def test_a_bad_live_report_is_refused_before_anything_is_sent() -> None:
    """Each kind of bad report, handed to a host mid-episode: AdapterError naming the bad value, and
    no segment sent on it."""
    em = Emulator(EmulatorConfig(scene_seed=3, world="living", env_version="v1"))
    em.stop()
    good = em.reports.latest()
    cases = {
        "nan in the target": (lambda d: d["target"].update(point=[float("nan"), 0, 0]), r"'point' must be 3 finite"),
        "a negative age": (lambda d: d["camera"].update(branch_ages=[-1] * 2), r"branch_ages holds -1"),
        "ages for another layout": (lambda d: d["camera"].update(branch_ages=[0]), r"has 1 entries, expected one per"),
        "no frame counter": (lambda d: d.pop("frame"), r"needs 'frame'"),
        "no layout": (lambda d: d.pop("layout"), r"needs 'layout'"),
        "no camera flags": (lambda d: d.pop("camera"), r"needs 'camera'"),
        "frames going back": (lambda d: d.update(frame=0), r"frame 0 .* came after frame 1"),
        "a wrong format": (lambda d: d.update(format="dragonpick-target/0"), r"format 'dragonpick-target/0'"),
        "a clearance layout of other cladodes": (lambda d: d["clearance_layout"].update(branches=[]), r"has 0 branch"),
    }
    for name, (spoil, message) in cases.items():
        box = ReportBox()
        box.publish(good)
        link = _NoWire()
        ad = Adapter(link, make_policy("scripted"), LiveTarget(box, "twin"), AdapterConfig(pick=em.pick))
        ad.begin(_telemetry(em))
        box.publish({**good, "frame": 1})
        ad.step(_telemetry(em))
        bad = json.loads(json.dumps({**good, "frame": 2}))
        spoil(bad)
        box.publish(bad)
        with pytest.raises(AdapterError, match=message):
            ad.step(_telemetry(em))
        assert len(link.sent) == 1, name  # the good step's only
        assert ad.counters["camera_error"] == 1


def test_a_live_report_is_read_live_and_of_the_hosts_world(tmp_path: Path, capsys) -> None:
    """A live report (one with a frame) is refused by the sources that read once, naming the file and
    --live; a live source refuses a report of another world than the host's (naming both); the host
    CLI refuses a moving world without --live (exit 2, one line)."""
    from policies.deploy.__main__ import main
    from policies.deploy.host import DictTarget, FileTarget, TargetError

    em = Emulator(EmulatorConfig(scene_seed=3, world="living", env_version="v1"))
    em.stop()
    q = em.ctrl.q.copy()
    path = em.write_target(tmp_path / "live.json")
    with pytest.raises(TargetError, match=rf"{re.escape(str(path))} is a live camera's report .*--live"):
        FileTarget(path).get(q)
    with pytest.raises(TargetError, match=r"twin: a live camera's report .*LiveTarget"):
        DictTarget(em.twin(), "twin").get(q)
    assert LiveFileTarget(path, world="living").get(q).frame == 0
    assert LiveTarget(em.reports, "twin", world="living").get(q).frame == 0
    with pytest.raises(TargetError, match=r"the camera's world is 'living', the host's \(--world\) None"):
        LiveFileTarget(path, world=None).get(q)
    with pytest.raises(TargetError, match=r"world is 'living', the host's \(--world\) 'calm.yaml'"):
        LiveTarget(em.reports, "twin", world="calm.yaml").get(q)
    args = ["--policy", "scripted", "--port", str(tmp_path / "no-port"), "--target-json", str(path)]
    assert main([*args, "--world", "living", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --world living:") and "--live" in err and "\n" not in err, err


@pytest.mark.parametrize("fault", ["torn", "stale"])
def test_a_bad_or_stale_live_report_file_stops_the_arm(fault: str, tmp_path: Path) -> None:
    """Over a real pty: the living twin rewrites its report file each period, the host reads it
    (LiveFileTarget); mid-run the camera stops (stale) or leaves a torn file. The host stops the arm
    with a message naming it; nothing is sent after; the controller brakes the arm to rest."""
    em = Emulator(EmulatorConfig(scene_seed=3, world="living", env_version="v1", time_scale=2.0))
    path = em.write_target(tmp_path / "live.json")
    em.report_file = path
    em.start()
    at: dict[str, int] = {}
    try:
        with Link(em.port) as link:
            ad = Adapter(link, make_policy("scripted"), LiveFileTarget(path), AdapterConfig(pick=em.pick, max_time=8))

            def until() -> bool:
                if ad.steps == 8 and not at:  # the camera fails, 0.8 s into the episode
                    em.report_file = None
                    at["sent"] = ad.counters["segments_sent"]
                    if fault == "torn":
                        path.write_text(path.read_text()[:200])
                return False

            with pytest.raises(AdapterError) as err:
                ad.run(until=until)
            assert wait_for(lambda: em.ctrl.idle and em.state() == p.McuState.IDLE, timeout=5.0)
    finally:
        em.stop()
    msg = str(err.value)
    assert msg.startswith("camera report refused, arm stopped:") and str(path) in msg, msg
    assert isinstance(err.value, CameraRefused)  # the type deploy_check reads: an error of the run, not a stall
    if fault == "torn":
        assert "not JSON" in msg and ad.steps == 8, msg
    else:  # the file's last frame (7, or 8 if it came before the camera stopped), then 3 periods more
        frame = int(re.search(r"still frame (\d+),", msg).group(1))
        assert frame in (7, 8) and "no new frame for 4 control periods" in msg and "at most 3" in msg, msg
        assert ad.steps == frame + 4 and ad.counters["camera_late"] == 4
    assert ad.counters["segments_sent"] == ad.steps  # nothing sent on the bad report's period
    assert ad.counters["stops"] >= 1 and em.events["stop"] >= 1  # the STOP reached the controller
    assert at["sent"] == 8 and em.error is None and em.faults == p.Fault(0)


def test_deploy_check_runs_the_living_orchard(tmp_path: Path) -> None:
    """Two living scenes (one enclosed) through eval.deploy_check: the deployed run agrees with the
    env's, scene by scene and to the control period, and the host used a new camera frame each step:
    step n the run's frame n (frame 0 at reset), so its last frame is its steps less one."""
    from eval.deploy_check import main

    out = tmp_path / "dc"
    args = ["--policy", "scripted", "--world", "living", "--scenes", "2", "--seed", "6", "--time-scale", "3"]
    assert main([*args, "--out", str(out), "--no-progress"]) == 0
    res = json.loads(out.with_suffix(".json").read_text())
    assert res["world"] == "living" and res["mix"] == "living" and res["env_id"] == "DragonFruitPick-v1"
    assert [r["bucket"] for r in res["per_scene"]] == ["enclosed", "none"]
    assert res["agreement"] == 1.0 and res["env"]["successes"] == 2 and not res["errors"], res["per_scene"]
    for r in res["per_scene"]:
        d = r["deployed"]
        assert abs(r["deployed_time_s"] - r["env_time_s"]) <= 0.1 + 1e-9, r
        steps = round(r["env_time_s"] / 0.1)
        assert d["scene_bucket"] == r["bucket"], d  # the env's scene
        assert d["camera_frames"] >= steps and d["camera_late"] <= 2, d
        if not d["disturbed"] and not d["camera_late"]:  # each step on its own period's frame
            assert d["host_frame"] == d["host_steps"] - 1 + d["periods_missed"], d
        # late frames do not add up: only the last steps' own lateness shows
        assert d["host_frame"] >= d["host_steps"] - 1 + d["periods_missed"] - d["camera_late"], d
    assert res["scene_mismatches"] == []
    assert "world `living`" in out.with_suffix(".md").read_text()
