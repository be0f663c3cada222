"""eval.replay: an evaluated episode re-run from its seeds, served by viser and opened in chromium."""

import json
import shutil
import socket
import subprocess
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
from matplotlib.colors import rgb_to_hsv

from eval import replay
from eval.trace import trace_run_episode

REPORTS = Path(__file__).resolve().parents[2] / "docs" / "reports"
RUN = REPORTS / "eval_heavy" / "rrt_connect"  # committed: episode 89 touched a branch the camera missed
EPISODE = 89


@pytest.fixture(scope="module")
def trace():
    return trace_run_episode(RUN, EPISODE)


def test_the_trace_is_the_recorded_episode(trace):
    want = next(r for r in json.loads((RUN / "results.json").read_text())["episodes_detail"] if r["index"] == EPISODE)
    assert (trace.record.steps, trace.record.contact_steps, trace.record.success) == (
        want["steps"],
        want["contact_steps"],
        want["success"],
    )
    assert trace.pos.shape == (want["steps"] + 1, len(trace.role), 3)
    assert int(trace.contact_step.sum()) == want["contact_steps"] and want["contact_unseen"]
    assert {"seen", "unseen", "arm", "fruit"} <= set(trace.role)
    arm = np.array([r == "arm" for r in trace.role])
    branch = np.array([r in ("seen", "unseen") for r in trace.role])
    assert np.ptp(trace.pos[:, arm], axis=0).max() > 0.1  # the arm moves
    assert np.ptp(trace.pos[:, branch], axis=0).max() == 0  # still branches (v0)
    touching = [k for k in np.flatnonzero(trace.contact_step) if len(trace.contacts[k])]
    assert touching, "contact points at the steps the env counted a contact"


def test_a_record_the_code_no_longer_reproduces_is_refused(tmp_path):
    res = json.loads((RUN / "results.json").read_text())
    row = next(r for r in res["episodes_detail"] if r["index"] == EPISODE)
    row["steps"] += 1
    (tmp_path / "results.json").write_text(json.dumps(res))
    with pytest.raises(ValueError, match=r"re-ran differently \(steps 44 -> 43\)"):
        trace_run_episode(tmp_path, EPISODE)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["{tmp}/nothing"], "results.json not found"),
        ([str(REPORTS / "eval_heavy")], "is a comparison: give one policy's folder"),
        ([str(RUN), "--episode", "500"], "episode 500: the run"),
        ([str(RUN), "--episode", "-1"], "--episode -1: expected an index >= 0"),
        ([str(RUN), "--host", "nosuch.invalid"], "--host nosuch.invalid: not an address of this machine"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, message):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    try:
        code = replay.main(args)
    except SystemExit as e:  # argparse's own errors
        code = e.code
    assert code == 2
    assert message in capsys.readouterr().err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _screenshot(port: int, path: Path) -> np.ndarray:
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    assert chromium, "Debian's chromium is needed (make installs it)"
    cmd = [chromium, "--headless", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
    cmd += ["--window-size=900,640", "--virtual-time-budget=10000", f"--screenshot={path}", f"http://127.0.0.1:{port}"]
    subprocess.run(cmd, capture_output=True, timeout=180, check=True)
    return iio.imread(path)[..., :3]


def _arm_pixels(image: np.ndarray) -> np.ndarray:
    """The arm's orange (rgba .9 .5 .1 in the MJCF, shaded): hue 18-40 deg, saturated, bright. The
    left 40 px hold the orange bar of viser's "software WebGL" notice."""
    hsv = rgb_to_hsv(image / 255.0)
    mask = (hsv[..., 0] * 360 > 18) & (hsv[..., 0] * 360 < 40) & (hsv[..., 1] > 0.35) & (hsv[..., 2] > 0.5)
    mask[:, :40] = False
    return np.argwhere(mask)


def _shot_with_arm(port: int, path: Path, tries: int = 3) -> np.ndarray:
    """A screenshot, taken again (up to `tries`) while it shows no arm: chromium's virtual-time budget
    does not wait for viser's websocket, which on a loaded machine may deliver the scene after it."""
    for _ in range(tries):
        image = _screenshot(port, path)
        if len(_arm_pixels(image)) > 300:
            break
    return image


def test_chromium_shows_the_arm_and_the_slider_moves_it(trace, tmp_path):
    server = replay.Replay(trace, port=_free_port())
    try:
        first = _shot_with_arm(server.port, tmp_path / "first.png")
        server.show(trace.steps)
        last = _shot_with_arm(server.port, tmp_path / "last.png")
    finally:
        server.stop()
    a, b = _arm_pixels(first), _arm_pixels(last)
    assert len(a) > 300 and len(b) > 300, (len(a), len(b))
    assert np.linalg.norm(a.mean(0) - b.mean(0)) > 10  # the arm is drawn where the step puts it
    # the scene, left of the GUI panel (its legend has a square of each colour)
    hsv = rgb_to_hsv(last[:, 40 : int(0.6 * last.shape[1])] / 255.0)
    hue, sat = hsv[..., 0] * 360, hsv[..., 1]
    assert ((hue > 100) & (hue < 150) & (sat > 0.2)).sum() > 1000  # detected branches, green
    assert ((hue > 230) & (hue < 265) & (sat > 0.15)).sum() > 300  # the branch it missed, violet (0.85 opaque)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("{not json", "not valid JSON"),
        (
            '{"policy_spec": "scripted", "mix": "default", "episodes_detail": []}',
            "expected the results of python -m eval",
        ),
        (
            '{"policy": "s", "policy_spec": "scripted", "mix": "default", "seed": 0, "episodes": 0, '
            '"episodes_detail": []}',
            "the run has no episodes",
        ),
    ],
)
def test_a_malformed_results_file_is_named_not_a_traceback(tmp_path, content, message):
    (tmp_path / "results.json").write_text(content)
    with pytest.raises(ValueError, match=message):
        trace_run_episode(tmp_path, 0)


def test_a_living_run_replays_in_its_world():
    """Episode 5 of the living report (an enclosed scene the straight push solves by pushing a cladode
    aside) re-runs in the run's world, windy, compliant, live camera; in v1's defaults it would differ."""
    run = REPORTS / "living_windy" / "scripted"
    t = trace_run_episode(run, 5)
    assert t.record.success and t.record.steps == 31 and "world living" in t.title
    assert 0 < t.record.branch_force_peak < 15.0  # a push below the bruise force
    moved = np.abs(t.pos[-1] - t.pos[0])[[i for i, r in enumerate(t.role) if r in ("seen", "unseen")]].max()
    assert moved > 0.005  # the cladodes sway and give way: the world moves in the replay
