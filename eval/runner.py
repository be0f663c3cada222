"""Evaluate picking policies on DragonFruitPick-v0: one policy (`evaluate`) or several on the same seeds
(`compare`), each into its own directory of results.json, summary.md and a plot (`python -m eval`).

The pieces: one episode and its picking cycle, the seed rule and the failure reasons in
eval/episodes.py; the episode record in eval/records.py; the worker pool in eval/pool.py (on Ray:
eval/ray_pool.py); success
rates with Wilson intervals in eval/aggregate.py; the files in eval/report.py.
"""

from __future__ import annotations

import os
import time
from collections import Counter
from pathlib import Path

from eval.aggregate import compare_summary, summarize
from eval.batch import DEFAULT_BATCH
from eval.pool import run_episodes
from eval.report import write_compare, write_results


def evaluate(
    spec: str,
    episodes: int,
    seed: int,
    out: Path | str,
    mix: str = "default",
    workers: int | None = None,
    cycle: bool = False,
    progress: bool = True,
    label: str | None = None,
    ray: bool = False,
    batch: int = DEFAULT_BATCH,
) -> dict:
    """Run one policy, write DIR/results.json, summary.md and success_vs_occlusion.png; return the
    results. ray: the episodes run on Ray actors (Ray initialized; workers=None: one per cluster CPU);
    batch: episodes at a time per process on the batched env (eval/batch.py)."""
    from policies.registry import policy_label

    label = label or policy_label(spec)
    if ray:
        from eval.ray_pool import actor_count

        n_workers = actor_count(workers, episodes)
    else:
        n_workers = min((os.cpu_count() or 1) if workers is None else int(workers), episodes)
    t0 = time.perf_counter()
    records = run_episodes(spec, episodes, seed, mix, n_workers, cycle, progress, desc=label, ray=ray, batch=batch)
    wall_s = time.perf_counter() - t0
    res = summarize(records, policy=label, spec=spec, seed=seed, mix=mix, workers=n_workers, wall_s=wall_s, cycle=cycle)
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
    mix: str = "default",
    workers: int | None = None,
    cycle: bool = False,
    progress: bool = True,
    ray: bool = False,
    batch: int = DEFAULT_BATCH,
) -> dict:
    """Each policy on the same seeds into DIR/<policy>/, then DIR/compare.json, compare.md and
    success_vs_occlusion.png with every policy's curve (ray and batch as in `evaluate`)."""
    out = Path(out)
    labels = unique_labels(specs)
    results = {
        lab: evaluate(s, episodes, seed, out / lab, mix, workers, cycle, progress, label=lab, ray=ray, batch=batch)
        for s, lab in zip(specs, labels)
    }
    cmp = compare_summary(results, specs, episodes, seed, mix)
    write_compare(cmp, results, out)
    return cmp
