"""Evaluate picking policies on DragonFruitPick-v0: one policy (`evaluate`) or several on the same seeds
(`compare`), each into its own directory of results.json, summary.md and a plot (`python -m eval`).

The pieces: one episode and its picking cycle, the seed rule and the failure reasons in
eval/episodes.py; the episode record in eval/records.py; the worker pool in eval/pool.py (on Ray:
eval/ray_pool.py); success
rates with Wilson intervals in eval/aggregate.py; the files in eval/report.py.

`world`: the env config is a world's (a preset of envs.config.PRESETS or a YAML file of PickConfig
fields, eval.episodes.env_config) with `mix` on top; mix None: the world's own mix, else "default".
The results then record it (`world`: its name and the fields that differ from the defaults).
"""

from __future__ import annotations

import os
import time
from collections import Counter
from pathlib import Path

from eval.aggregate import compare_summary, summarize
from eval.batch import DEFAULT_BATCH
from eval.episodes import check_policy_world, env_config, resolve_world, world_record
from eval.pool import run_episodes
from eval.report import write_compare, write_results


def evaluate(
    spec: str,
    episodes: int,
    seed: int,
    out: Path | str,
    mix: str | None = None,
    workers: int | None = None,
    cycle: bool = False,
    progress: bool = True,
    label: str | None = None,
    ray: bool = False,
    batch: int = DEFAULT_BATCH,
    world=None,
) -> dict:
    """Run one policy, write DIR/results.json, summary.md and success_vs_occlusion.png; return the
    results. ray: the episodes run on Ray actors (Ray initialized; workers=None: one per cluster CPU);
    batch: episodes at a time per process on the batched env (eval/batch.py); world: the env config's
    world (module docstring; ValueError for a bad one, or a learned policy that cannot act in it)."""
    from policies.registry import make_policy, policy_label

    label = label or policy_label(spec)
    config = env_config(mix, world)
    if world is not None:
        world = resolve_world(world)
        check_policy_world(make_policy(spec), spec, config, world)
    mix = config.mix
    if ray:
        from eval.ray_pool import actor_count

        n_workers = actor_count(workers, episodes)
    else:
        n_workers = min((os.cpu_count() or 1) if workers is None else int(workers), episodes)
    t0 = time.perf_counter()
    records = run_episodes(
        spec, episodes, seed, mix, n_workers, cycle, progress, desc=label, ray=ray, batch=batch, world=world
    )
    wall_s = time.perf_counter() - t0
    res = summarize(
        records, policy=label, spec=spec, seed=seed, mix=mix, workers=n_workers, wall_s=wall_s, cycle=cycle,
        world=None if world is None else world_record(world, config),
    )  # fmt: skip
    write_results(res, Path(out))
    return res


def unique_labels(specs: list[str]) -> list[str]:
    """The policies' labels, a repeated one numbered from its second use on (scripted, scripted-2)."""
    from policies.registry import policy_label

    seen: Counter = Counter()
    out = []
    for s in specs:
        base = policy_label(s)
        seen[base] += 1
        out.append(base if seen[base] == 1 else f"{base}-{seen[base]}")
    return out


def compare(
    specs: list[str],
    episodes: int,
    seed: int,
    out: Path | str,
    mix: str | None = None,
    workers: int | None = None,
    cycle: bool = False,
    progress: bool = True,
    ray: bool = False,
    batch: int = DEFAULT_BATCH,
    world=None,
) -> dict:
    """Each policy on the same seeds into DIR/<policy>/, then DIR/compare.json, compare.md and
    success_vs_occlusion.png with every policy's curve (ray, batch and world as in `evaluate`)."""
    from policies.registry import make_policy

    out = Path(out)
    labels = unique_labels(specs)
    config = env_config(mix, world)
    if world is not None:  # every policy's error before the first one runs
        world = resolve_world(world)
        for s in specs:
            check_policy_world(make_policy(s), s, config, world)
    results = {
        lab: evaluate(
            s, episodes, seed, out / lab, mix, workers, cycle, progress, label=lab, ray=ray, batch=batch, world=world
        )
        for s, lab in zip(specs, labels)
    }
    record = None if world is None else world_record(world, config)
    cmp = compare_summary(results, specs, episodes, seed, config.mix, world=record)
    write_compare(cmp, results, out)
    return cmp
