"""The living twin's camera: DragonFruitPick-v1's camera pipeline run on the twin's own geometry each
control period, with the environment's code (envs.camera.Camera.step / capture, envs.detections.
SeenBranches) and generator, so that for the same seed and motion it reports what the env's camera
does: the cut pose (jitter, dropouts, the fruit followed), one frame late with detection="live" (the
branches seen so far, each as last seen, and their ages), and where the seen cladodes are now."""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from envs.camera import Frame
from envs.config import PickConfig
from envs.detections import SeenBranches
from envs.scene.orchard import Layout
from envs.task import World
from policies.deploy.camera_report import layout_to_dict, report_dict


class TwinCamera:
    """One episode's camera of a twin World: step() once per control period after the world's
    after_period (as DragonFruitPickEnv._camera_step), report() the camera's report after it."""

    def __init__(self, world: World, rng: np.random.Generator, pick: PickConfig) -> None:
        """`rng`: the generator the world's reset drew from, as the env's np_random after reset."""
        if world.episode is None:
            raise ValueError("TwinCamera: the world has no episode (reset it first)")
        self.world, self.rng = world, rng
        self.compliant = pick.branches == "compliant"
        self.frame = 0  # control periods since reset
        self._dicts: dict[int, tuple[Layout, dict[str, Any]]] = {}  # layout_to_dict, by layout role
        if pick.detection == "live":
            self.memory: SeenBranches | None = SeenBranches(len(world.handles.branch_mocap))
            self._next = self._capture()  # the reset frame, which the first period delivers again
            self.memory.reset(self._next.layout, self._next.seen)
            world.contacts.seen_branch = self.memory.ever  # what the camera has seen so far
        else:
            self.memory = None
            self._reset_seen = world.episode.seen_layout()

    def _capture(self) -> Frame:
        w = self.world
        mujoco.mj_kinematics(w.model, w.data)
        return w.camera.capture(w.handles.current_layout(w.data))

    def step(self) -> None:
        """The camera's control period: a new report or a dropout; live, the last frame delivered
        (its occlusion drives the dropout, its detections the memory) and this one captured."""
        cam = self.world.camera
        if self.memory is None:
            cam.step(self.rng, self.world.episode.scene.occlusion.view)
        else:
            frame = self._next
            cam.step(self.rng, frame.view)
            self.memory.update(frame.layout, frame.seen, fruit_valid=bool(cam.valid))
            self._next = self._capture()
        self.frame += 1

    def seen_layout(self) -> Layout:
        """The scene as the camera reports it (the env's seen_layout())."""
        return self._reset_seen if self.memory is None else self.memory.layout()

    def _seen_mask(self) -> np.ndarray:
        return self.memory.ever if self.memory is not None else self.world.episode.seen_branch

    def clearance_layout(self) -> Layout | None:
        """The seen branches where they are now (the env's clearances measure to them); None on a
        rigid scene, where that is the seen layout."""
        if not self.compliant:
            return None
        w = self.world
        if self.memory is None:
            mujoco.mj_kinematics(w.model, w.data)
            now = w.handles.current_layout(w.data)
        else:
            now = self._next.layout  # captured at this period's end: the geometry now
        idx = np.flatnonzero(self._seen_mask()).tolist()
        return Layout(now.fruit, now.row_x, tuple(now.branches[b] for b in idx))

    def _layout_dict(self, role: int, lay: Layout) -> dict[str, Any]:
        held = self._dicts.get(role)
        if held is None or held[0] is not lay:
            held = self._dicts[role] = (lay, layout_to_dict(lay))
        return held[1]

    def report(self, t: float, **meta: Any) -> dict[str, Any]:
        """The camera's report now (camera_report's live format), made at controller time t [s]."""
        cam = self.world.camera
        seen = self.seen_layout()
        clear = self.clearance_layout()
        ages = self.memory.layout_ages() if self.memory is not None else None
        return report_dict(
            cam.report, self._layout_dict(0, seen), cam.valid, cam.age, ages=ages,
            clearance=None if clear is None else self._layout_dict(1, clear), frame=self.frame, time=t, **meta,
        )  # fmt: skip
