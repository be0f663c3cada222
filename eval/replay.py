"""Replay an evaluated episode in the browser: `python -m eval.replay RUN_DIR --episode N`.

Serves a local page (viser) with the scene, the arm's motion on a time slider (and a play button),
the branches the camera detected and those it missed in two colours, the arm's contacts marked in
red at the steps they happened, the TCP's path and the true cut point. RUN_DIR is one policy's
folder of `python -m eval --out` (results.json); the episode is re-run from its seeds and checked
against the record (eval/trace.py). Ctrl-C stops the server.
"""

from __future__ import annotations

import argparse
import socket
import sys
import threading
import time
from pathlib import Path

import mujoco
import numpy as np

from eval.trace import EpisodeTrace, trace_run_episode
from policies.registry import PolicyUnavailableError

#: colours (RGB 0-255) of the geoms whose role the picture stresses; the others keep the MJCF's
ROLE_COLOR = {"seen": (60, 170, 75), "unseen": (120, 110, 235)}
CONTACT_COLOR = (230, 30, 30)
CUT_COLOR = (250, 200, 0)
LEGEND = (
    "**Legend**: <span style='color:#3caa4b'>■</span> branch the camera detected · "
    "<span style='color:#786eeb'>■</span> branch it missed · <span style='color:#e61e1e'>●</span> arm contact · "
    "<span style='color:#fac800'>●</span> true cut point"
)


def geom_mesh(kind: int, size: np.ndarray):
    """A trimesh of a MuJoCo geom in its own frame (None for a plane or an unsupported type)."""
    import trimesh

    g = mujoco.mjtGeom
    if kind == g.mjGEOM_BOX:
        return trimesh.creation.box(extents=2 * size)
    if kind == g.mjGEOM_CYLINDER:
        return trimesh.creation.cylinder(radius=size[0], height=2 * size[1], sections=24)
    if kind == g.mjGEOM_CAPSULE:
        return trimesh.creation.capsule(height=2 * size[1], radius=size[0], count=(16, 16))
    if kind == g.mjGEOM_SPHERE:
        return trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    if kind == g.mjGEOM_ELLIPSOID:
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
        mesh.apply_scale(size)
        return mesh
    return None


def _rgb(rgba: np.ndarray) -> tuple[int, int, int]:
    return tuple(int(round(255 * float(c))) for c in rgba[:3])


class Replay:
    """A viser server showing one EpisodeTrace; `show(step)` poses the scene at a control step."""

    def __init__(self, trace: EpisodeTrace, host: str = "127.0.0.1", port: int = 8080):
        try:
            import viser
        except ImportError:
            raise ImportError("eval.replay needs viser: pip install -e '.[viz]' (the Makefile installs it)") from None

        self.trace = trace
        self.server = server = viser.ViserServer(host=host, port=port, verbose=False)
        self.port = server.get_port()
        self._geoms: dict[int, object] = {}
        self._contact_handles: dict[int, object] = {}
        self._build_scene()
        self._build_gui()
        self._playing = threading.Event()
        self._stopped = threading.Event()
        self._player = threading.Thread(target=self._play, daemon=True, name="replay-player")
        self._player.start()
        self.show(0)

    # -- scene ------------------------------------------------------------------------------------
    def _build_scene(self) -> None:
        t, scene = self.trace, self.server.scene
        # geoms that move or turn during the episode
        moving = (np.ptp(t.pos, axis=0).max(axis=1) > 0) | (np.ptp(t.quat, axis=0).max(axis=1) > 0)
        for g, role in enumerate(t.role):
            if role == "hidden" or t.geom_rgba[g, 3] == 0:
                continue
            if role == "ground":
                scene.add_grid("/ground", width=6.0, height=6.0, cell_size=0.25, position=(0.0, 0.0, 0.0))
                continue
            mesh = geom_mesh(int(t.geom_type[g]), t.geom_size[g])
            if mesh is None:
                continue
            self._geoms[g] = scene.add_mesh_simple(
                f"/{role}/{t.names[g]}",
                vertices=np.asarray(mesh.vertices, np.float32),
                faces=np.asarray(mesh.faces, np.uint32),
                color=ROLE_COLOR.get(role, _rgb(t.geom_rgba[g])),
                opacity=0.85 if role in ROLE_COLOR else None,
                position=t.pos[0, g],
                wxyz=t.quat[0, g],
            )
        self._moving = [g for g in self._geoms if moving[g]]
        scene.add_icosphere("/cut_point", radius=0.012, color=CUT_COLOR, position=t.cut_point)
        scene.add_spline_catmull_rom("/tcp_path", points=t.tcp, color=(40, 40, 40), thickness=0.004)
        for k, points in enumerate(t.contacts):
            if t.contact_step[k] and len(points):
                self._contact_handles[k] = scene.add_point_cloud(
                    f"/contacts/step{k}", points=points.astype(np.float32), colors=CONTACT_COLOR, point_size=0.03
                )
        # from behind the arm and to its side, looking across it at the row
        look = 0.5 * (t.tcp[0] + t.cut_point)
        back = (t.tcp[0] - t.cut_point) * (1.0, 1.0, 0.0)
        back /= max(np.linalg.norm(back), 1e-9)
        side = np.cross((0.0, 0.0, 1.0), back)
        self.server.initial_camera.look_at = tuple(look)
        self.server.initial_camera.position = tuple(look + 1.7 * back + 1.2 * side + (0.0, 0.0, 0.9))
        self.server.initial_camera.up = (0.0, 0.0, 1.0)

    def _build_gui(self) -> None:
        t, gui = self.trace, self.server.gui
        r = t.record
        outcome = "success" if r.success else f"failed ({r.failure})"
        gui.add_markdown(f"**{t.title}**  \n{outcome} after {r.time_s:.1f} s, {r.contact_steps} steps with contact")
        gui.add_markdown(LEGEND)
        marks = tuple(int(k) for k in np.flatnonzero(t.contact_step))  # ticks at the contact steps
        self.slider = gui.add_slider("step", min=0, max=t.steps, step=1, initial_value=0, marks=marks or None)
        self.play = gui.add_checkbox("play", initial_value=False)
        self.status = gui.add_markdown("")
        self.slider.on_update(lambda _: self._pose(int(self.slider.value)))
        self.play.on_update(lambda _: self._playing.set() if self.play.value else self._playing.clear())

    def show(self, step: int) -> None:
        """Move the slider to control step `step` (clipped to the episode) and pose the scene there."""
        step = int(np.clip(step, 0, self.trace.steps))
        if int(self.slider.value) != step:
            self.slider.value = step
        self._pose(step)

    def _pose(self, step: int) -> None:
        """Pose the arm at control step `step` and show the contacts up to it."""
        t = self.trace
        with self.server.atomic():
            for g in self._moving:
                h = self._geoms[g]
                h.position, h.wxyz = t.pos[step, g], t.quat[step, g]
            for k, h in self._contact_handles.items():
                h.visible = k <= step
        touching = " · **contact**" if t.contact_step[step] else ""
        self.status.content = f"t = {t.time[step]:.1f} s (step {step} of {t.steps}){touching}"

    def _play(self) -> None:
        dt = float(self.trace.time[1] - self.trace.time[0]) if self.trace.steps else 0.1
        while not self._stopped.is_set():
            if self._playing.wait(0.2) and not self._stopped.is_set():
                self.show((int(self.slider.value) + 1) % (self.trace.steps + 1))
                time.sleep(dt)

    def stop(self) -> None:
        """Stop the player and the server."""
        self._stopped.set()
        self._playing.set()
        self.server.stop()


def main(argv: list[str] | None = None) -> int:
    """CLI: re-run an episode of a run directory and serve its replay until Ctrl-C; exit 2 for bad input."""
    ap = argparse.ArgumentParser(prog="python -m eval.replay", description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path, help="one policy's folder of python -m eval --out (holds results.json)")
    ap.add_argument("--episode", type=int, default=0, help="episode index in the run (default 0)")
    ap.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1: this machine only)")
    ap.add_argument("--port", type=int, default=8080, help="port (default 8080; the next free one if taken)")
    args = ap.parse_args(argv)
    if args.episode < 0:
        ap.error(f"--episode {args.episode}: expected an index >= 0")
    if not 1 <= args.port <= 65535:
        ap.error(f"--port {args.port}: expected 1..65535")
    try:  # viser would hang in its own thread on a name that does not resolve or an address not ours
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind((socket.gethostbyname(args.host), 0))
    except OSError as e:
        ap.error(f"--host {args.host}: not an address of this machine ({e.strerror or e})")
    try:
        trace = trace_run_episode(args.run_dir, args.episode)
    except (ValueError, FileNotFoundError, PolicyUnavailableError) as e:
        print(f"python -m eval.replay: error: {e}", file=sys.stderr)
        return 2
    try:
        replay = Replay(trace, args.host, args.port)
    except (ImportError, OSError) as e:
        print(f"python -m eval.replay: error: {e}", file=sys.stderr)
        return 2
    r = trace.record
    print(
        f"{trace.title}: {'success' if r.success else r.failure}, {trace.steps} steps; "
        f"open http://{args.host}:{replay.port} (Ctrl-C stops)"
    )
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        replay.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
