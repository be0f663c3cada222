"""Episodes on Ray (eval/ray_pool.py, python -m eval --ray) on a local in-process instance: the same
records as a local run of the same seeds, in task order; an actor that cannot build its env fails
the run; without Ray, --ray is a one-line error naming the extra."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import ray

from eval import pool, ray_pool
from eval.__main__ import main
from eval.records import strip_timing

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False)
    yield
    ray.shutdown()


def test_cli_on_ray_gives_the_local_records(local_ray, tmp_path):
    common = ["--policy", "scripted", "--episodes", "6", "--seed", "7", "--no-progress"]
    assert main([*common, "--workers", "1", "--out", str(tmp_path / "local")]) == 0
    assert main([*common, "--ray", "--out", str(tmp_path / "ray")]) == 0
    here, there = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("local", "ray"))
    assert [r["index"] for r in there["episodes_detail"]] == list(range(6))
    assert strip_timing(there) == strip_timing(here)
    assert there["wall"]["workers"] == 2 and ray.is_initialized()  # the instance it found is left running


def test_tasks_come_back_in_task_order_with_their_options(local_ray):
    # failure analysis' kinds of task: a replay, an oracle camera, another planner draw
    tasks = [(0, 11), (1, 11, {"detect_all": True}), (2, 12, None, 99), (3, 5)]
    here = pool.run_tasks("scripted", tasks, "default", workers=1, progress=False)
    there = ray_pool.run_tasks("scripted", tasks, "default", workers=2, progress=False)
    assert [r.index for r in there] == [0, 1, 2, 3]
    assert [strip_timing(r.to_json()) for r in there] == [strip_timing(r.to_json()) for r in here]


def test_an_actor_that_cannot_build_its_env_fails_the_run(local_ray):
    with pytest.raises(RuntimeError, match="could not build its environment"):
        ray_pool.run_tasks("scripted", [(0, 1)], "foggy", workers=1, progress=False)


def test_ray_missing_is_a_one_line_error(tmp_path):
    code = (
        "import sys; sys.modules['ray'] = None\n"  # import ray raises ImportError
        "from eval.__main__ import main\n"
        f"sys.exit(main(['--policy', 'scripted', '--episodes', '1', '--ray', '--out', {str(tmp_path)!r}]))"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 2, (p.stdout, p.stderr)
    err = p.stderr.strip()
    assert "pip install -e '.[ray]'" in err and "Traceback" not in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "results.json").exists()
