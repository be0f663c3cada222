"""The living orchard's live-file deployment end to end through the two command-line programs, over a
real pty (docs/deploy.md): `python -m policies.deploy.emulator --world living` serves one scene and
rewrites its live camera report each control period; `python -m policies.deploy --live` follows that
file and drives the arm to the cut pose. Both are subprocesses; the emulator is ended by its pid."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
PY = sys.executable
#: A living scene the scripted policy solves (docs/deploy.md's example: reached at 2.8 s, 9 mm).
SEED = 6


def test_the_host_cli_follows_the_emulator_clis_live_report_to_the_cut_pose(tmp_path: Path) -> None:
    run_json, target, log = tmp_path / "run.json", tmp_path / "target.json", tmp_path / "telemetry.csv"
    emulator = [PY, "-m", "policies.deploy.emulator", "--scene-seed", str(SEED), "--world", "living",
                "--env-version", "v1", "--time-scale", "2",
                "--out", str(run_json), "--target-out", str(target)]  # fmt: skip
    proc = subprocess.Popen(emulator, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        head = [proc.stdout.readline(), proc.stdout.readline()]  # PORT /dev/pts/N, TARGET path
        assert head[0].startswith("PORT /dev/") and head[1].split()[1] == str(target), (head, proc.poll())
        port = head[0].split()[1]
        host = [PY, "-m", "policies.deploy", "--policy", "scripted", "--port", port, "--target-json", str(target),
                "--world", "living", "--log", str(log), "--no-progress"]  # fmt: skip

        # without --live the host refuses the living world before it opens the port (the arm never moves)
        r = subprocess.run(host, cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
        assert r.stderr.startswith("error: --world living") and "--live" in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and not log.exists()

        r = subprocess.run([*host, "--live"], cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, (r.returncode, r.stdout, r.stderr)
        assert "pick: the cut pose reached" in r.stdout, r.stdout
        time.sleep(0.4)  # the line quiet past the watchdog (3 heartbeat periods): the host has left
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    last = proc.stdout.read()

    s = json.loads(log.with_suffix(".summary.json").read_text())
    assert s["policy"] == "scripted" and s["ended"] == "max_time" and s["estimated_reached"] is True
    assert s["steps"] > 20 and s["counters"]["segments_sent"] == s["steps"], s["counters"]
    assert s["target_source"] == str(target)
    # it followed the live file, a new frame each control period, not one read at the start
    assert 0.9 * s["steps"] <= s["camera_frame"] <= s["steps"], (s["camera_frame"], s["steps"])
    assert s["counters"].get("camera_late", 0) <= 0.1 * s["steps"], s["counters"]
    assert s["events"].get("camera_error", 0) == 0, s["events"]
    report = json.loads(target.read_text())
    assert report["world"] == "living" and report["scene_seed"] == SEED and report["frame"] >= s["camera_frame"]

    # the emulator's verdict agrees: every segment the host sent applied (but one a stop overtook), the true
    # cut pose reached
    rep = json.loads(run_json.read_text())
    assert rep["config"]["world"] == "living" and rep["scene_seed"] == SEED and rep["sessions"] == 1
    # the host's last segment and its closing STOP can reach the MCU in one burst: the stop wins, and that
    # segment never starts (segment_superseded_by_stop)
    superseded = rep["events"].get("segment_superseded_by_stop", 0)
    assert superseded <= 1 and rep["segments"]["applied"] + superseded == s["counters"]["segments_sent"], (
        rep["segments"], s["counters"], rep["events"],
    )  # fmt: skip
    assert rep["segments"]["rejected"] == 0
    # reached within the episode's time (the fruit sways on: where the arm ends once the host has left
    # depends on how long the emulator ran on)
    assert rep["target"]["reached_at"] is not None and rep["target"]["success"] is True, rep["target"]
    assert rep["camera_frames"] >= s["camera_frame"]  # its live camera ran the whole run
    assert rep["error"] is None and not rep["internal_errors"]
    assert "faults seen none" in last, last  # its "V-cut pose reached" is where the arm ends, as `reached` above
