"""The camera's detections as observation features (DragonFruitPick-v1): the fruit body and the
N_NEAREST detected cladodes nearest to the arm, as geometry in the base frame and relative to the
tool, zero-padded with a presence flag. Built from a Layout (what the camera pipeline reports), so
the environment and the deployment adapter compute the same numbers with the same code.
SeenBranches is the live camera's memory (PickConfig.detection="live"): each branch's last-seen
geometry and how many control steps ago that was.
"""

from __future__ import annotations

import numba
import numpy as np

from envs.scene.orchard import WING_THICKNESS, Branch, Fruit, Layout
from envs.scene.sampler import BASE

#: Detected cladodes in the observation, nearest to the arm first.
N_NEAREST = 6
FRUIT_SIZE = 8
BRANCH_SIZE = 18

#: (name, size, meaning, unit, scaling), after envs.observation.OBS_LAYOUT in v1's observation.
FRUIT_LAYOUT = (
    (
        "fruit",
        FRUIT_SIZE,
        "the fruit body (an obstacle too): its centre minus the TCP (x, y, z), its axis from base to tip "
        "(unit x, y, z), radius, length",
        "m, -, m, m",
        "-",
    ),
)
BRANCH_LAYOUT = tuple(
    (
        f"branch{k}",
        BRANCH_SIZE,
        f"the {'nearest' if k == 0 else f'{k + 1}th nearest'} detected cladode to the arm (distance from its centre "
        "line to the link centres and the TCP): present (1/0), start and end of its centre line minus the TCP "
        "(2 x 3), start and end in the base frame (2 x 3), its first wing's direction (unit x, y, z), wing width, "
        "wing thickness; zeros when absent",
        "-, m, m, -, m, m",
        "-",
    )
    for k in range(N_NEAREST)
)
DETECTION_LAYOUT = FRUIT_LAYOUT + BRANCH_LAYOUT
DETECTION_DIM = FRUIT_SIZE + N_NEAREST * BRANCH_SIZE


class LayoutArrays:
    """A layout's fruit and cladodes as base-frame arrays, made once per layout (a reset or a new
    camera report), so that each step's features are one compiled call."""

    def __init__(self, layout: Layout):
        self.layout = layout
        br = layout.branches
        self.starts = np.array([b.start - BASE for b in br]).reshape(-1, 3)
        self.ends = np.array([b.end() - BASE for b in br]).reshape(-1, 3)
        self.wing0 = np.array([b.wing0 for b in br], dtype=float).reshape(-1, 3)
        self.widths = np.array([b.wing_width for b in br], dtype=float)
        f = layout.fruit
        axis = np.asarray(f.axis, float)
        self.fruit = np.concatenate(
            [f.cut_point + axis * (f.length / 2 - f.embed) - BASE, axis, [f.radius, f.length]]
        )  # centre (base frame), axis, radius, length
        #: the layout index of the cladode in each branch slot of the last features, -1 when empty
        self.slots = np.full(N_NEAREST, -1, dtype=np.int64)


@numba.njit(cache=True, nogil=True)
def _features(starts, ends, wing0, widths, thickness, fruit, arm_points, tcp, k_nearest, out, slots):
    """Fill out (FRUIT_SIZE + k_nearest * BRANCH_SIZE) with the fruit and the nearest cladodes, and
    slots (k_nearest) with the layout index of each slot's cladode (-1: empty)."""
    out[:] = 0.0
    slots[:] = -1
    for j in range(3):
        out[j] = fruit[j] - tcp[j]
    out[3:8] = fruit[3:8]
    n = starts.shape[0]
    if n == 0:
        return
    dist = np.empty(n)
    for b in range(n):  # squared distance from the centre line (a segment) to the nearest arm point
        best = np.inf
        s0, s1, s2 = ends[b, 0] - starts[b, 0], ends[b, 1] - starts[b, 1], ends[b, 2] - starts[b, 2]
        ll = s0 * s0 + s1 * s1 + s2 * s2
        for p in range(arm_points.shape[0]):
            w0, w1, w2 = (
                arm_points[p, 0] - starts[b, 0],
                arm_points[p, 1] - starts[b, 1],
                arm_points[p, 2] - starts[b, 2],
            )
            t = min(max((w0 * s0 + w1 * s1 + w2 * s2) / ll, 0.0), 1.0) if ll > 0.0 else 0.0
            d0, d1, d2 = w0 - t * s0, w1 - t * s1, w2 - t * s2
            best = min(best, d0 * d0 + d1 * d1 + d2 * d2)
        dist[b] = best
    order = np.argsort(dist, kind="mergesort")  # stable: equal distances keep the layout's order
    for slot in range(min(n, k_nearest)):
        b = order[slot]
        slots[slot] = b
        o = FRUIT_SIZE + slot * BRANCH_SIZE
        out[o] = 1.0
        for j in range(3):
            out[o + 1 + j] = starts[b, j] - tcp[j]
            out[o + 4 + j] = ends[b, j] - tcp[j]
            out[o + 7 + j] = starts[b, j]
            out[o + 10 + j] = ends[b, j]
            out[o + 13 + j] = wing0[b, j]
        out[o + 16] = widths[b]
        out[o + 17] = thickness


def detection_features(arrays: LayoutArrays, arm_points: np.ndarray, tcp: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Write DETECTION_LAYOUT's values into `out` (DETECTION_DIM): `arm_points` (m, 3) are the arm's
    link centres and `tcp` the TCP position, all in the base frame. Returns the slot order,
    `arrays.slots`: the index into the layout's branches of each branch slot's cladode (-1: empty)."""
    a = arrays
    _features(a.starts, a.ends, a.wing0, a.widths, WING_THICKNESS, a.fruit, arm_points, tcp, N_NEAREST, out, a.slots)
    return a.slots


class SeenBranches:
    """The live camera's memory of one episode (PickConfig.detection="live"): for each branch of the
    pool it has seen, the geometry it was last seen with and its age, control steps since then; and
    the fruit as last reported (held through dropouts). reset() with the episode's first frame, then
    update() with each frame the camera delivers."""

    def __init__(self, n_pool: int):
        self.n_pool = n_pool
        self.last: list[Branch | None] = [None] * n_pool  # per pool branch: as last seen
        self.age = np.zeros(n_pool, dtype=np.int64)  # per pool branch: steps since last seen
        self.ever = np.zeros(n_pool, bool)  # per pool branch: seen this episode
        self._fruit: Fruit | None = None
        self._row_x = 0.0
        self._layout: Layout | None = None

    def reset(self, layout: Layout, seen: np.ndarray) -> None:
        """A new episode whose first frame saw `seen` (per branch of `layout`, the reset geometry)."""
        self.last = [None] * self.n_pool
        self.age = np.zeros(self.n_pool, dtype=np.int64)
        self.ever = np.zeros(self.n_pool, bool)  # a new array: ArmContacts.seen_branch may hold the old one
        self._fruit, self._row_x, self._layout = layout.fruit, layout.row_x, None
        self.update(layout, seen, fruit_valid=True)

    def update(self, layout: Layout, seen: np.ndarray, fruit_valid: bool) -> None:
        """A delivered frame of `layout` that saw `seen` (per branch of `layout`, pool order); its fruit
        replaces the last one where the frame had a detection (`fruit_valid`)."""
        self.age[self.ever] += 1
        idx = np.flatnonzero(seen)
        self.age[idx] = 0
        self.ever[idx] = True
        for b in idx.tolist():
            self.last[b] = layout.branches[b]
        if fruit_valid:
            self._fruit = layout.fruit
        self._row_x = layout.row_x

    def layout(self) -> Layout:
        """The scene as the camera has seen it: the fruit as last reported and each branch seen this
        episode as last seen, in pool order (the same object while nothing changed)."""
        branches = tuple(self.last[b] for b in np.flatnonzero(self.ever).tolist())
        old = self._layout
        if (
            old is None
            or old.fruit is not self._fruit
            or old.row_x != self._row_x
            or len(old.branches) != len(branches)
            or any(a is not b for a, b in zip(old.branches, branches))
        ):
            self._layout = Layout(self._fruit, self._row_x, branches)
        return self._layout

    def layout_ages(self) -> np.ndarray:
        """The age of each branch of layout() (control steps since it was seen)."""
        return self.age[self.ever]

    def visible(self, branch_geoms: np.ndarray) -> np.ndarray:
        """Wing geoms of the branches seen this episode (SceneHandles.branch_geoms, pool rows)."""
        return np.array(branch_geoms[self.ever].ravel(), dtype=int)
