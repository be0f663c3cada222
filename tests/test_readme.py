"""The README's quick start runs as written."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def quick_start_blocks() -> list[str]:
    section = README.read_text().split("## Quick start", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, re.S)


def test_the_quick_start_runs_a_baseline_episode_to_its_end(capsys):
    blocks = quick_start_blocks()
    assert len(blocks) == 2 and "make_policy" in blocks[0]
    scope: dict = {}
    exec(compile(blocks[0], "README quick start", "exec"), scope)  # noqa: S102 (our own README)
    info, policy = scope["info"], scope["policy"]
    assert scope["terminated"] or scope["truncated"]
    assert info["is_success"] and policy.stats()["planned"]  # the seed's heavy scene, solved by RRT-Connect
    assert scope["env"].unwrapped.config.mix == "heavy"
    assert capsys.readouterr().out.startswith("True ")


def test_the_quick_start_sb3_block_builds_its_model(tmp_path, monkeypatch):
    block = quick_start_blocks()[1]
    assert "model.learn(" in block
    monkeypatch.chdir(tmp_path)
    short = block.replace("total_timesteps=50_000", "total_timesteps=8")  # the algorithm, not a run
    scope: dict = {}
    exec(compile(short.replace("seed=0,", "seed=0, learning_starts=4,"), "README SB3 block", "exec"), scope)  # noqa: S102
    assert (tmp_path / "runs/sac/model.zip").exists()
