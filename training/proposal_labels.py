"""Demonstrations for the proposal network: for each blocked scene, the fastest clear (via-point,
switch) candidates found by random shooting (uniform draws) and a local refinement around the best
(Gaussian steps in the network's output space), checked as the policy's own decision checks them.
The labels are what a network of K outputs should cover; scenes with no clear candidate get none."""

from __future__ import annotations

import multiprocessing as mp
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from policies.proposals import uniform_proposals
from policies.seen_scene import MARGIN
from policies.via_decision import decode, encode
from training.proposal_env import BlockedScene, SceneSource


@dataclass(frozen=True)
class LabelSettings:
    """uniform: random candidates per scene; refine: local steps around the best, of std sigma;
    labels: the clear candidates kept per scene, fastest first, each at least `spread` (largest via
    coordinate, output units) from those kept before it, so that the K outputs learn distinct ways
    round; pool: the fastest clear uniform candidates the labels are picked from; margin: a clearance
    [m] a label keeps from everything seen as well as the decision's own zones (None: those alone),
    wider than the decision's so that a network's imitation error stays inside it; a scene where no
    uniform candidate keeps both gets the decision's labels."""

    mix: str | dict = "obstructed"
    uniform: int = 128
    refine: int = 32
    sigma: float = 0.05
    labels: int = 4
    spread: float = 0.1
    pool: int = 16
    margin: float | None = None

    def validate(self) -> None:
        """ValueError naming the first bad setting."""
        for name in ("uniform", "labels", "pool"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"proposal config field 'labels.{name}' = {v!r}, expected a positive integer")
        if not isinstance(self.refine, int) or self.refine < 0:
            raise ValueError(f"proposal config field 'labels.refine' = {self.refine!r}, expected an integer >= 0")
        for name in ("sigma", "spread"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not 0 <= v <= 2:
                raise ValueError(f"proposal config field 'labels.{name}' = {v!r}, expected a number in [0, 2]")
        m = self.margin
        if m is not None and (not isinstance(m, (int, float)) or isinstance(m, bool) or not MARGIN <= m <= 0.1):
            raise ValueError(
                f"proposal config field 'labels.margin' = {m!r}, expected null or a clearance in [{MARGIN}, 0.1] m "
                "(at least the decision's margin)"
            )


def diverse(codes: np.ndarray, steps: np.ndarray, n: int, spread: float) -> np.ndarray:
    """Indices of up to n candidates, fastest first, each `spread` or more (largest of its via
    coordinates) from every one picked before."""
    picked: list[int] = []
    for i in np.argsort(steps, kind="stable"):
        if all(np.abs(codes[i, :6] - codes[j, :6]).max() >= spread for j in picked):
            picked.append(int(i))
            if len(picked) == n:
                break
    return np.array(picked, int)


def label_scene(
    src: SceneSource, scene: BlockedScene, s: LabelSettings, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """(labels (n, 7), predicted steps (n,)), fastest first, n <= s.labels (0: nothing clear found);
    the scene must be the one the source loaded last. With s.margin each label keeps that margin as
    well as the decision's zones, where some candidate does (else the decision's zones alone)."""
    c, start, goal = src.checker, scene.start, scene.goal
    vias, sw = uniform_proposals(None, start, goal, s.uniform, rng)
    passes = [[scene.zones]] if s.margin is None else [[scene.zones, c.zones(start, goal, s.margin)], [scene.zones]]
    for zones in passes:
        codes, steps = [], []
        best = c.ranked(start, goal, vias, sw, zones, max(s.pool, s.labels))[0]  # clear in every zone
        codes += [encode(vias[i : i + 1], sw[i : i + 1], start, goal)[0] for i, _ in best]
        steps += [n for _, n in best]
        if best and s.refine:
            a = np.clip(codes[0] + rng.normal(0.0, s.sigma, (s.refine, 7)), -1.0, 1.0)
            rv, rs = decode(a, start, goal)
            best = c.ranked(start, goal, rv, rs, zones, s.labels)[0]
            codes += [encode(rv[i : i + 1], rs[i : i + 1], start, goal)[0] for i, _ in best]
            steps += [n for _, n in best]
        if codes:
            codes_a, steps_a = np.array(codes), np.array(steps, int)
            keep = diverse(codes_a, steps_a, s.labels, s.spread)
            return codes_a[keep], steps_a[keep]
    return np.zeros((0, 7)), np.zeros(0, int)


def _collect(args: tuple[list[int], LabelSettings, dict | None]) -> list[tuple]:
    seeds, s, world = args
    src = SceneSource(s.mix, world)
    out = []
    for seed in seeds:
        scene = src.blocked(seed)
        if scene is None:
            out.append(None)
            continue
        labels, steps = label_scene(src, scene, s, np.random.default_rng(seed))
        out.append((scene.obs.astype(np.float32), labels, steps))
    return out


def collect(
    seeds: list[int], s: LabelSettings, workers: int = 1, progress: bool = True, world: dict | None = None
) -> dict[str, np.ndarray]:
    """Labels for the blocked scenes among `seeds` in `world` (PickConfig fields; None: v1's defaults):
    obs (N, obs_dim), labels (N, s.labels, 7) padded,
    mask (N, s.labels), steps (N, s.labels; 0 where padded), plus counts of seeds tried and blocked."""
    chunks = [seeds[i : i + 64] for i in range(0, len(seeds), 64)]
    results: list = []
    bar = tqdm(total=len(seeds), desc="labels", disable=not progress, unit="scene")
    if workers > 1:
        with mp.get_context("spawn").Pool(workers) as pool:
            for part in pool.imap(_collect, [(c, s, world) for c in chunks]):
                results += part
                bar.update(len(part))
    else:
        for c in chunks:
            part = _collect((c, s, world))
            results += part
            bar.update(len(part))
    bar.close()
    rows = [r for r in results if r is not None and len(r[1])]
    n, L = len(rows), s.labels
    obs_dim = rows[0][0].shape[0] if rows else 0
    labels, mask, steps = np.zeros((n, L, 7), np.float32), np.zeros((n, L), bool), np.zeros((n, L), int)
    for i, (_, lab, st) in enumerate(rows):
        labels[i, : len(lab)], mask[i, : len(lab)], steps[i, : len(st)] = lab, True, st
    return {
        "obs": np.array([r[0] for r in rows], np.float32).reshape(n, obs_dim),
        "labels": labels,
        "mask": mask,
        "steps": steps,
        "tried": np.array(len(seeds)),
        "blocked": np.array(sum(r is not None for r in results)),
    }
