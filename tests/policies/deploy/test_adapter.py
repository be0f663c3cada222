"""The host adapter: the environment's observation, the gate (hypothesis over random and non-finite
actions), target sources, the controller clock and the sent targets, and end to end over a real pty
against the emulator: the scripted policy reaches the V-cut pose, also on a line with 1 % byte
corruption and 5 % frame loss; the CLI's errors, replay, and eval.deploy_check on 3 scenes."""

from __future__ import annotations

import gc
import json
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from envs.config import PickConfig, VisionConfig
from envs.picking import DragonFruitPickEnv, DragonFruitPickV1Env
from envs.robot import params as P
from policies.deploy import protocol as p
from policies.deploy.emulator import Emulator, EmulatorConfig
from policies.deploy.host import (
    Adapter,
    AdapterConfig,
    AdapterError,
    DictTarget,
    FileTarget,
    Gate,
    McuClock,
    PoseTarget,
    SentTargets,
    TargetError,
    read_log,
    replay,
)
from policies.deploy.link import Link, TelemetrySample
from policies.scripted import ScriptedPolicy

from waiting import wait_for

SCALE = 2.0  # the emulator fixture's time scale (conftest.py)


# --- a link without a wire, for the adapter's own logic ---------------------------------------------
class FakeLink:
    tick = 1e-3
    telemetry_period = 0.02
    url = "fake://"

    def __init__(self) -> None:
        self.error = None
        self.stats = {"stop_sent": 0}
        self.nacks: deque = deque()
        self.on_telemetry = None
        self.decoder = p.Decoder()
        self.sent: list[tuple[int, p.SegmentCmd, int]] = []  # seq, command, adapter step
        self.stops: list[int] = []
        self.seq = 0
        self.adapter: Adapter | None = None

    def send_segment(self, cmd: p.SegmentCmd) -> int:
        self.seq = p.seq_next(self.seq)
        self.sent.append((self.seq, cmd, self.adapter.steps if self.adapter else 0))
        return self.seq

    def stop(self, wait: bool = False) -> None:
        self.stops.append(self.adapter.steps if self.adapter else 0)

    def clear(self) -> None:
        pass


def sample(
    q, qd=None, tick: int = 0, t: float = 0.0, state=p.McuState.IDLE, last: int = 0, faults: int = 0
) -> TelemetrySample:
    qd = np.zeros(6) if qd is None else qd
    z = np.zeros(6)
    return TelemetrySample(p.Telemetry(tick, last, 0, faults, state, q, qd, z), t)


class Scripted:
    """A policy that plays a list of actions."""

    name = "actions"

    def __init__(self, actions) -> None:
        self.actions = list(actions)

    def reset(self, view) -> None:
        self.view = view

    def act(self, obs):
        return self.actions.pop(0) if self.actions else np.zeros(6)

    def stats(self):
        return {}


def _target_at(q: np.ndarray) -> DictTarget:
    from envs.robot import kinematics as K

    g = K.fk_unchecked(q)
    return DictTarget(
        {
            "target": {
                "point": g[:3, 3].tolist(),
                "approach": g[:3, 2].tolist(),
                "roll_ref": g[:3, 0].tolist(),
                "q": q.tolist(),
            }
        }
    )


# --- observation --------------------------------------------------------------------------------------
@pytest.mark.parametrize("vision, version", [("env", "v0"), ("perfect", "v0"), ("env", "v1"), ("perfect", "v1")])
def test_observation_is_the_environments(vision: str, version: str) -> None:
    """Same scene, state and camera report: the adapter's vector equals DragonFruitPickEnv's (v1:
    DragonFruitPickV1Env's, the camera's detections built from the reported layout)."""
    seed, mix = 4, "heavy"
    pick = PickConfig(mix=mix, vision=VisionConfig.perfect() if vision == "perfect" else VisionConfig())
    env = (DragonFruitPickEnv if version == "v0" else DragonFruitPickV1Env)(pick)
    obs, _ = env.reset(seed=seed)
    em = Emulator(EmulatorConfig(scene_seed=seed, mix=mix, vision=vision, env_version=version))
    try:
        twin = em.twin()
    finally:
        em.stop()
    assert twin["layout"]["branches"], "a heavy scene whose camera sees branches"
    link = FakeLink()
    policy = Scripted([])
    policy.env_version = version
    ad = Adapter(link, policy, DictTarget(twin), AdapterConfig(pick=pick))
    ad.begin(sample(env.q, env.qd))
    assert ad.observe().shape == env.observation_space.shape
    ad._q_cmd = env.q_cmd.copy()
    np.testing.assert_allclose(ad.observe(), obs, atol=2e-5)
    if vision == "perfect":  # the camera does not move: compare along a trajectory too
        import mujoco

        rng = np.random.default_rng(0)
        for _ in range(6):
            obs, *_ = env.step(rng.uniform(-1, 1, 6))
            ad._take(sample(env.q, env.qd))
            ad._q_cmd, ad.steps = env.q_cmd.copy(), env.steps
            mine = ad.observe()
            # After mj_step the geom poses are those of the step's start (MuJoCo integrates after
            # its kinematics), so the env's clearances lag q by one physics step; with the poses
            # made current the two vectors agree to float32.
            np.testing.assert_allclose(mine, obs, atol=2e-2)
            mujoco.mj_kinematics(env.model, env.data)
            np.testing.assert_allclose(mine, env._obs(), atol=2e-5)


# --- gate ---------------------------------------------------------------------------------------------
_finite = st.floats(-4, 4, allow_nan=False)
_any = st.floats(allow_nan=True, allow_infinity=True, width=64)
ACTIONS = st.one_of(
    st.lists(_finite, min_size=6, max_size=6),
    st.lists(st.one_of(_finite, _any), min_size=6, max_size=6),
    st.lists(_finite, min_size=0, max_size=8),  # wrong shapes
    st.just([np.nan] * 6),
)
_GATE_ADAPTERS: dict[str, Adapter] = {}


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    start=st.lists(st.floats(0, 1), min_size=6, max_size=6),
    actions=st.lists(ACTIONS, min_size=1, max_size=25),
    narrow=st.booleans(),
)
def test_gate_never_lets_a_target_past_a_joint_limit(start, actions, narrow) -> None:
    span = P.JOINT_UPPER - P.JOINT_LOWER
    lo, hi = (P.JOINT_LOWER + 0.1 * span, P.JOINT_UPPER - 0.2 * span) if narrow else (P.JOINT_LOWER, P.JOINT_UPPER)
    q = lo + np.asarray(start) * (hi - lo)
    link = FakeLink()
    key = str(narrow)
    if key not in _GATE_ADAPTERS:  # one compiled scene model per limit set: the test stays fast
        _GATE_ADAPTERS[key] = Adapter(
            link, Scripted([]), _target_at(q), AdapterConfig(q_min=tuple(lo), q_max=tuple(hi))
        )
    ad = _GATE_ADAPTERS[key]
    ad.link, ad.policy, ad.source = link, Scripted(actions), _target_at(q)
    ad.events.clear()
    ad.counters.clear()
    link.adapter = ad
    ad.clock = McuClock(link.tick)
    t, tick = 100.0, 0
    for k in range(5):  # a calibrated clock (rate 1)
        ad._on_telemetry(sample(q, tick=tick, t=t))
        t, tick = t + 0.1, tick + 100
    ad.begin(sample(q, tick=tick, t=t))
    for k in range(len(actions)):
        s = sample(np.clip(ad.q_cmd, lo, hi), None, tick, t, p.McuState.MOVING, link.seq)  # a perfect controller
        ad._on_telemetry(s)
        n_sent, n_stops, n_clamps = len(link.sent), len(link.stops), ad.counters["position_clamp"]
        prev = ad.q_cmd.copy()
        ad.step(s)
        a = np.asarray(actions[k], dtype=float)
        if a.shape != (6,) or not np.all(np.isfinite(a)):
            assert len(link.sent) == n_sent, "a segment was sent for a non-finite action"
            assert len(link.stops) == n_stops + 1, "a non-finite action must stop the arm"
            np.testing.assert_array_equal(ad.q_cmd, prev)
        else:
            raw = prev + np.clip(a, -1, 1) * ad.step_size
            np.testing.assert_allclose(ad.q_cmd, np.clip(raw, lo, hi))  # the env's update, then the gate
            if np.any((raw < lo) | (raw > hi)):
                assert ad.counters["position_clamp"] == n_clamps + 1, "a clamp was not logged"
        assert np.all(ad.q_cmd >= lo) and np.all(ad.q_cmd <= hi)
        t, tick = t + 0.1, tick + 100
    for _, cmd, _ in link.sent:
        q1 = np.asarray(cmd.q1)
        assert np.all(q1 >= np.float32(lo) - 1e-6) and np.all(q1 <= np.float32(hi) + 1e-6)


def test_gate_takes_only_six_finite_numbers() -> None:
    assert Gate.finite_action([0, 0, np.inf, 0, 0, 0]) is None and Gate.finite_action("x") is None
    assert Gate.finite_action([1] * 5) is None and Gate.finite_action([0.5] * 6) is not None
    gate = Gate(P.JOINT_LOWER, P.JOINT_UPPER)
    over = P.JOINT_UPPER + 0.1
    q, clipped = gate.clamp_target(over)
    np.testing.assert_array_equal(q, P.JOINT_UPPER)
    assert clipped.all()


# --- clock and sent targets -----------------------------------------------------------------------------------
def test_clock_estimates_rate_and_offset() -> None:
    c = McuClock(1e-3)
    rng = np.random.default_rng(1)
    for k in range(100):  # telemetry every 20 ms of a controller running 3x, received 0-3 ms late
        mcu = 5.0 + 0.02 * k
        c.observe(int(round(mcu * 1000)), (mcu - 5.0) / 3 + 10.0 + rng.uniform(0, 0.003))
    assert c.rate() == pytest.approx(3.0, rel=0.02)
    assert c.now(10.0 + 99 * 0.02 / 3) == pytest.approx(5.0 + 99 * 0.02, abs=0.004)
    assert c.observe(5, 20.0) == 5  # a controller restart
    assert c.span() == 0.0


def test_sent_targets_follow_what_telemetry_confirms() -> None:
    t = SentTargets()
    for seq in (1, 2, 3, 4):
        t.record(seq, np.full(6, 0.1 * seq))
    assert t.running() is None
    t.confirm(2)  # 1 never showed: lost, or overtaken within a telemetry period
    np.testing.assert_allclose(t.running(), 0.2)
    assert t.unconfirmed == 1 and list(t.sent) == [2, 3, 4]
    assert t.reject(3) and not t.reject(3)  # NACKed: never ran
    t.confirm(2)
    t.confirm(4)
    assert t.unconfirmed == 1 and list(t.sent) == [4]  # 2 was confirmed before, 3 NACKed
    t.confirm(99)  # not ours (a previous session): ignored
    np.testing.assert_allclose(t.running(), 0.4)


# --- target sources -------------------------------------------------------------------------------------
def test_target_sources(tmp_path: Path, emulator) -> None:
    em = emulator()
    path = em.write_target(tmp_path / "twin.json")
    info = FileTarget(path).get(em.scene.q_start)
    np.testing.assert_allclose(info.target.q, em.camera_target.q)
    assert len(info.layout.branches) == len(em.seen_layout.branches)
    # a q that belongs to another pose is refused, not silently obeyed (it used to run "TCP 8694 mm")
    far = json.loads(path.read_text())
    far["target"]["point"] = [5.0, 5.0, 5.0]
    (tmp_path / "far.json").write_text(json.dumps(far))
    with pytest.raises(TargetError, match="target.q puts the TCP"):
        FileTarget(tmp_path / "far.json").get(em.scene.q_start)
    # by hand: degrees at the edge, no joint goal (IK, the solution closest to the arm)
    g_point = em.true_target.point
    approach = em.true_target.approach
    hand = tmp_path / "hand.json"
    hand.write_text(
        json.dumps({"target": {"point": g_point.tolist(), "approach": approach.tolist(), "roll_deg": 10.0}})
    )
    info = FileTarget(hand).get(em.scene.q_start)
    from envs.robot import kinematics as K

    g = K.fk_unchecked(info.target.q)
    np.testing.assert_allclose(g[:3, 3], g_point, atol=1e-6)
    np.testing.assert_allclose(g[:3, 2], approach, atol=1e-6)
    assert info.layout.branches == ()
    cli = PoseTarget.parse(" ".join(f"{x:.9f}" for x in [*g_point, *approach]) + " 10")
    np.testing.assert_allclose(cli.get(em.scene.q_start).target.q, info.target.q, atol=1e-6)
    for bad in ("1 2 3", "a b c d e f g", "1 2 3 0 0 0 5", "nan 0 0 1 0 0 0"):
        with pytest.raises(TargetError):
            PoseTarget.parse(bad).get(em.scene.q_start)
    with pytest.raises(TargetError, match="unreachable"):
        PoseTarget.parse("-3 0 0.4 -1 0 0 0").get(em.scene.q_start)
    with pytest.raises(TargetError, match="not found"):
        FileTarget(tmp_path / "missing.json").get(em.scene.q_start)
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(TargetError):
        FileTarget(tmp_path / "broken.json").get(em.scene.q_start)
    (tmp_path / "short.json").write_text(
        json.dumps({"target": {"point": [1, 2], "approach": [1, 0, 0], "roll_deg": 0}})
    )
    with pytest.raises(TargetError, match="point"):
        FileTarget(tmp_path / "short.json").get(em.scene.q_start)


# --- end to end over a pty ------------------------------------------------------------------------------
def _run(em: Emulator, policy=None, max_time: float = 10.0, settle_after: float = 0.5, **cfg) -> tuple[dict, Adapter]:
    with Link(em.port) as link:
        ad = Adapter(
            link,
            policy or ScriptedPolicy(),
            DictTarget(em.twin()),
            AdapterConfig(max_time=max_time, settle=False, **cfg),
        )
        summary = ad.run(until=lambda: em.reached_at is not None and em.elapsed - em.reached_at > settle_after)
    return summary, ad


def test_scripted_policy_reaches_the_vcut_pose(emulator, tmp_path: Path) -> None:
    em = emulator(scene_seed=1)
    summary, ad = _run(em, log_path=tmp_path / "tel.csv")
    assert em.reached_at is not None and em.reached_at <= 10.0
    assert em.at_target(), em.pose_errors()
    rep = em.report()
    assert rep["target"]["success"] and not rep["target"]["contact"]
    assert rep["segments"]["applied"] >= 20 and rep["segments"]["rejected"] <= 2
    assert summary["counters"].get("clamps", 0) == 0 and summary["estimated_reached"]
    assert summary["clock_rate"] == pytest.approx(SCALE, rel=0.1)
    cols = read_log(tmp_path / "tel.csv")
    assert len(cols["tick"]) > 100 and np.all(np.diff(cols["tick"]) > 0)
    np.testing.assert_allclose(cols["power_j4"], cols["tau_j4"] * cols["qd_j4"], rtol=1e-4, atol=1e-6)
    png = replay(tmp_path / "tel.csv", tmp_path / "tel.png")
    assert png.stat().st_size > 10_000


def test_reaches_with_corruption_and_frame_loss(emulator) -> None:
    em = emulator(scene_seed=1, corrupt=0.01, drop=0.05, fault_seed=11, time_scale=3.0)
    summary, ad = _run(em, max_time=30.0)
    assert em.at_target(), (em.pose_errors(), summary["counters"])
    w = em.report()["wire"]
    assert w.get("rx_bytes_corrupted", 0) + w.get("rx_frames_dropped", 0) > 0 and w.get("tx_bytes_corrupted", 0) > 0
    assert summary["counters"]["segments_unconfirmed"] > 0  # telemetry never showed some of them
    assert not em.report()["target"]["contact"]


# --- CLI -------------------------------------------------------------------------------------------------
def _cli(argv: list[str], capsys) -> tuple[int, str, str]:
    from policies.deploy.__main__ import main

    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


def test_cli_run_and_replay(emulator, tmp_path: Path, capsys) -> None:
    em = emulator(scene_seed=2)
    twin = em.write_target(tmp_path / "twin.json")
    log = tmp_path / "run" / "tel.csv"
    rc, out, err = _cli(
        [
            "--policy",
            "scripted",
            "--port",
            em.port,
            "--target-json",
            str(twin),
            "--log",
            str(log),
            "--max-time",
            "5",
            "--no-progress",
        ],
        capsys,
    )
    assert rc == 0, err
    assert "deploy: scripted" in out and "pick: the cut pose reached" in out
    assert em.at_target(), em.pose_errors()
    summary = json.loads(log.with_suffix(".summary.json").read_text())
    assert summary["steps"] == 50 and summary["estimated_reached"]
    np.testing.assert_allclose(summary["mcu_target"], summary["q_cmd"], atol=1e-6)  # the last target arrived
    # the run's time on the controller's clock, not the controller's uptime
    assert 4.5 <= summary["run_time_s"] <= 6.0 and summary["run_time_s"] < summary["mcu_uptime_s"], summary
    # a run too short to get there completes with exit status 1 and says so
    em2 = emulator(scene_seed=3)
    twin2 = em2.write_target(tmp_path / "twin2.json")
    rc, out, err = _cli(
        ["--policy", "scripted", "--port", em2.port, "--target-json", str(twin2), "--log", str(tmp_path / "short.csv"),
         "--max-time", "0.3", "--no-progress"],
        capsys,
    )  # fmt: skip
    assert rc == 1 and "pick: the cut pose NOT reached" in out, (out, err)
    assert log.with_suffix(".summary.md").exists() and log.with_suffix(".events.jsonl").exists()
    rc, out, err = _cli(["replay", str(log), "--out", str(tmp_path / "tel.png")], capsys)
    assert rc == 0 and (tmp_path / "tel.png").stat().st_size > 10_000
    rc, out, err = _cli(["replay", str(twin), "--out", str(tmp_path / "x.png")], capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1


def test_cli_bad_input_exits_2_with_one_line(emulator, tmp_path: Path, capsys) -> None:
    target = ["--target", "-0.8 0 0.4 -1 0 0 0"]
    rc, _, err = _cli(["--policy", "scripted", "--port", "/dev/no-such-port", *target], capsys)
    assert rc == 2 and "/dev/no-such-port" in err and len(err.strip().splitlines()) == 1
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a policy")
    rc, _, err = _cli(["--policy", str(bad), "--port", "/dev/null", *target], capsys)
    assert rc == 2 and "bad.npz" in err and len(err.strip().splitlines()) == 1
    rc, _, err = _cli(["--policy", "no_such_policy", "--port", "/dev/null", *target], capsys)
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert err.count("no_such_policy") == 1, err  # not "policy 'x': unknown policy 'x'"
    rc, _, err = _cli(["--policy", "scripted", "--port", "/dev/null", "--target", "1 2 3"], capsys)
    assert rc == 2 and "7" in err
    # an unreachable target, found once the link is up: the arm is told to stop
    em = emulator()
    rc, _, err = _cli(
        ["--policy", "scripted", "--port", em.port, "--target", "-3 0 0.4 -1 0 0 0", "--log", str(tmp_path / "u.csv")],
        capsys,
    )
    assert rc == 2 and "unreachable" in err and len(err.strip().splitlines()) == 1
    assert wait_for(lambda: em.events["stop"] >= 1)


class Failing(ScriptedPolicy):
    name = "failing"

    def __init__(self, after: int) -> None:
        super().__init__()
        self.after, self.n = after, 0

    def act(self, obs):
        self.n += 1
        if self.n > self.after:
            raise RuntimeError("policy blew up")
        return super().act(obs)


def test_policy_failure_and_vanishing_device_stop_the_arm(emulator, tmp_path: Path) -> None:
    em = emulator()
    with Link(em.port) as link:
        ad = Adapter(link, Failing(after=8), DictTarget(em.twin()), AdapterConfig(max_time=5))
        with pytest.raises(AdapterError, match="policy blew up"):
            ad.run()
        assert wait_for(lambda: em.state() in (p.McuState.STOPPING, p.McuState.IDLE) and em.events["stop"] >= 1)
    assert wait_for(lambda: em.ctrl.idle, timeout=10)
    # the device goes away mid-run: a LinkError naming the port, no hang
    em2 = emulator()
    from policies.deploy.__main__ import main

    threading.Timer(1.5, em2.stop).start()
    t0 = time.monotonic()
    rc = main(
        [
            "--policy",
            "scripted",
            "--port",
            em2.port,
            "--target-json",
            str(em2.write_target(tmp_path / "t.json")),
            "--log",
            str(tmp_path / "v.csv"),
            "--no-progress",
        ]
    )
    assert rc == 2 and time.monotonic() - t0 < 8


def test_deploy_check_three_scenes(tmp_path: Path) -> None:
    from eval.deploy_check import main

    out = tmp_path / "deploy_check"
    assert (
        main(
            [
                "--policy",
                "scripted",
                "--scenes",
                "3",
                "--noisy",
                "1",
                "--out",
                str(out),
                "--time-scale",
                "3",
                "--no-progress",
            ]
        )
        == 0
    )
    res = json.loads(out.with_suffix(".json").read_text())
    assert res["scenes"] == 3 and len(res["per_scene"]) == 3
    assert res["env"]["episodes"] == res["deployed"]["episodes"] == 3
    assert res["env"]["successes"] >= 2  # the scripted pipeline on the default mix
    assert abs(res["env"]["successes"] - res["deployed"]["successes"]) <= 1
    assert not res["errors"]
    md = out.with_suffix(".md").read_text()
    assert "| environment |" in md and "| deployed" in md
    assert res["noisy"]["scenes"] == 1 and res["noisy"]["faults"] == {"corrupt": 0.01, "drop": 0.05, "latency": 0.02}
    assert "## On a noisy line" in md
    assert main(["--policy", "scripted", "--scenes", "2", "--noisy", "3", "--out", str(out)]) == 2


def test_streamed_line_stays_straight_through_the_float32_wire() -> None:
    """The MCU re-plans from its float64 setpoint to float32 targets on a line: the direction differs
    from the motion by ~1e-7, inside the motion law's 1e-4, so the re-plan keeps the line law."""
    from envs.robot.trapezoid import plan

    q0 = P.Q_PRE_PICK.copy()
    q0[3] = 1.0
    d = np.array([0.3, 0.02, 0.4, -0.3, 0.2, -0.25])
    f32 = lambda x: np.asarray(p.SegmentCmd.to(x).q1, float)  # noqa: E731 - as the wire carries it
    first = plan(q0, f32(q0 + 0.3 * d))
    q, v, _ = first.sample(0.4)
    target = f32(q0 + 0.6 * d)
    straight = plan(q, target, v0=v)
    assert len(set(np.round(straight.t_acc, 12))) == 1  # one law for all joints: the straight line
    ts = np.linspace(0, straight.duration, 50)
    frac = (straight.sample(ts)[0] - q) / (target - q)
    assert np.allclose(frac, frac[:, :1], atol=1e-6)


def test_watchdog_fault_before_the_first_step_is_cleared(emulator) -> None:
    em = emulator(scene_seed=3)

    class SlowStart(Adapter):
        def connect(self) -> None:
            super().connect()
            with em._lock:  # as if the host had stalled for more than 3 heartbeat periods
                em._raise_fault(p.Fault.WATCHDOG)

    with Link(em.port) as link:
        ad = SlowStart(link, ScriptedPolicy(), DictTarget(em.twin()), AdapterConfig(max_time=10, settle=False))
        summary = ad.run(until=lambda: em.reached_at is not None)
    assert summary["counters"]["watchdog_clear"] >= 1 and em.reached_at is not None  # more under machine load


def test_a_full_collection_mid_run_walks_only_the_runs_objects(emulator) -> None:
    """A full collection stops every thread, the link's heartbeat too, for as long as it walks the
    heap: 176 ms over a host's 270k objects (the scene, a policy, torch), past the watchdog's 150 ms.
    The run freezes the heap it starts with: collections mid-run walk only what the run allocates."""
    em = emulator(scene_seed=1)
    gc.unfreeze()  # the fixture's freeze undone: the run's own must do
    heap = [{"i": i, "s": (str(i),)} for i in range(150_000)]  # a host's heap, as a trained policy's
    pauses: list[float] = []

    def until() -> bool:
        if len(pauses) < 3 and (em.elapsed or 0.0) > 0.5 * (len(pauses) + 1):
            t = time.perf_counter()
            gc.collect()  # in the run loop, as the collector's own trigger would
            pauses.append(time.perf_counter() - t)
        return em.reached_at is not None

    with Link(em.port) as link:
        ad = Adapter(link, ScriptedPolicy(), DictTarget(em.twin()), AdapterConfig(max_time=10, settle=False))
        ad.run(until=until)
        events = dict(em.events)  # before the link closes (its silence then trips the watchdog at rest)
    assert gc.get_freeze_count() == 0  # unfrozen after the run
    t = time.perf_counter()
    gc.collect()
    unfrozen = time.perf_counter() - t
    # frozen: 0.1 ms each, against 75 ms for the same collection after the run (80 ms mid-run unfrozen)
    assert len(pauses) == 3 and max(pauses) < min(0.05, 0.1 * unfrozen), (pauses, unfrozen)
    assert events.get("watchdog", 0) == 0 and em.reached_at is not None, events
    del heap


def test_deploy_check_plans_the_scene_as_the_environment_does() -> None:
    """The deployed planner is seeded as eval.episodes seeds it, so scene by scene both sides run the
    same path (whatever OMPL's generator did before), and a disagreement is the stack's."""
    from envs.config import PickConfig
    from envs.picking import DragonFruitPickEnv
    from eval.deploy_check import run_deployed
    from eval.episodes import episode_seed
    from policies.planner import RRTConnectPolicy

    s = episode_seed(0, 4)
    env = DragonFruitPickEnv(PickConfig(mix="heavy"))
    env.reset(seed=s)
    ref = RRTConnectPolicy()
    ref.set_episode_seed(s)
    ref.reset(env)
    deployed = RRTConnectPolicy()
    deployed.set_episode_seed(12345)  # a generator state no run would start from
    run_deployed("rrt_connect", "heavy", s, time_scale=3.0, policy=deployed)
    assert len(ref.path) >= 3 and len(deployed.path) == len(ref.path)
    assert np.allclose(np.array(deployed.path), np.array(ref.path), atol=1e-9)


# --- the deployment's parts ------------------------------------------------------------------------------
def test_emulator_and_host_import_nothing_of_each_other() -> None:
    """They meet only in protocol, link and the camera report's format (a subprocess: a clean import)."""
    import subprocess
    import sys

    code = (
        "import sys, importlib; importlib.import_module(sys.argv[1]); "
        "print(sorted(m for m in sys.modules if m.startswith('policies.deploy.' + sys.argv[2])))"
    )
    for mod, other in (("policies.deploy.emulator", "host"), ("policies.deploy.host", "emulator")):
        out = subprocess.run([sys.executable, "-c", code, mod, other], capture_output=True, text=True, check=True)
        assert out.stdout.strip() == "[]", (mod, out.stdout)


def test_target_file_format_is_written_and_checked_from_one_constant(tmp_path: Path) -> None:
    from policies.deploy import camera_report

    root = Path(__file__).resolve().parents[3]
    holders = [f for f in (root / "policies").rglob("*.py") if camera_report.TARGET_FORMAT in f.read_text()]
    assert holders == [root / "policies" / "deploy" / "camera_report.py"]
    q = P.Q_PRE_PICK.copy()
    q[3] = 0.5
    report = _target_at(q).data
    (tmp_path / "ok.json").write_text(json.dumps({"format": camera_report.TARGET_FORMAT, **report}))
    np.testing.assert_allclose(FileTarget(tmp_path / "ok.json").get(q).target.q, q)
    (tmp_path / "old.json").write_text(json.dumps({"format": "dragonpick-target/0", **report}))
    with pytest.raises(TargetError, match="dragonpick-target/0"):
        FileTarget(tmp_path / "old.json").get(q)


_NO_TRAINER = """
import sys
class _NoTrainer:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("torch", "stable_baselines3", "tensorboard"):
            raise ImportError(f"{name} is not installed on this robot host")
sys.meta_path.insert(0, _NoTrainer())
import runpy
sys.argv = [sys.argv[1], *sys.argv[2:]]
runpy.run_module(sys.argv[0], run_name="__main__", alter_sys=True)
"""


def test_robot_host_runs_shipped_policies_without_a_trainer(emulator, tmp_path: Path) -> None:
    """`pip install .` without the train extra: deploy and evaluate the shipped policy (its planner and
    numpy network) in processes where importing torch, stable-baselines3 or tensorboard fails."""
    import subprocess
    import sys

    em = emulator(scene_seed=2)
    twin = em.write_target(tmp_path / "twin.json")

    def run(*argv):
        return subprocess.run([sys.executable, "-c", _NO_TRAINER, *argv], capture_output=True, text=True, timeout=300)

    r = run("policies.deploy", "--policy", "ppo_best4", "--port", em.port, "--target-json", str(twin), "--log",
            str(tmp_path / "tel.csv"), "--max-time", "6", "--no-progress")  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert em.reached_at is not None, em.report()["target"]
    r = run(
        "eval",
        "--policy",
        "ppo_best4",
        "--episodes",
        "2",
        "--mix",
        "clear",
        "--out",
        str(tmp_path / "ev"),
        "--workers",
        "1",
    )
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "ev" / "results.json").read_text())["episodes"] == 2
    r = run("training", "--config", "training/configs/ppo_best4.yaml")
    assert r.returncode == 2 and "train extra" in r.stderr
