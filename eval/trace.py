"""An evaluated episode re-run with what a replay shows: every geom's pose per control step, which
branches the camera detected, and where the arm touched the world.

An episode depends only on its seeds (eval/episodes.py), so a run's results.json (policy spec, mix,
world, per-episode env seed) is what the replay needs; `trace_run_episode` re-runs episode N of a run
directory through the runner and checks that the re-run ends as the record says. A mismatch means
the code or the policy file changed since the run, and is an error naming what differs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from envs.task import ArmContacts
from eval.episodes import EpisodeRunner, results_world
from eval.records import EpisodeRecord, load_results

#: record fields a re-run must reproduce for the replay to be the run's episode
CHECKED = ("success", "steps", "contact_steps", "hard_collision", "failure")


@dataclass
class EpisodeTrace:
    """What one episode looked like: the geoms (static properties) and their world poses per step."""

    geom_type: np.ndarray  # (G,) mjtGeom
    geom_size: np.ndarray  # (G, 3) MuJoCo's size parameters
    geom_rgba: np.ndarray  # (G, 4)
    role: list[str]  # per geom: "ground", "arm", "row", "seen", "unseen", "fruit", "hidden", "other"
    names: list[str]  # per geom
    pos: np.ndarray  # (T + 1, G, 3) world positions after reset and after each step
    quat: np.ndarray  # (T + 1, G, 4) world orientations (w, x, y, z)
    tcp: np.ndarray  # (T + 1, 3) TCP position [m, world]
    time: np.ndarray  # (T + 1,) s since reset
    contact_step: np.ndarray  # (T + 1,) bool: the step had an arm contact (the env's info)
    contacts: list[np.ndarray]  # per step: (n, 3) arm-versus-world contact points at its end [m, world]
    cut_point: np.ndarray  # (3,) the true cut point [m, world]
    record: EpisodeRecord
    title: str  # policy, mix, episode, seed

    @property
    def steps(self) -> int:
        """Control steps of the episode."""
        return len(self.time) - 1


class _Recorder:
    """Copies the env's state into a scratch MjData (the episode's own data stays untouched)."""

    def __init__(self, env):
        self.env = env
        self.scratch = mujoco.MjData(env.model)
        self.touching = ArmContacts(env.model, self.scratch, env.handles, env.config)  # the contract's pairs
        self.pos: list[np.ndarray] = []
        self.quat: list[np.ndarray] = []
        self.tcp: list[np.ndarray] = []
        self.contacts: list[np.ndarray] = []
        self.contact_step: list[bool] = []
        self._contact_steps = 0
        self.tcp_site = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_SITE, "tcp")

    def snap(self) -> None:
        """Record the current step: geom poses, TCP, contact points and the contact flag."""
        env, m, d = self.env, self.env.model, self.scratch
        d.qpos[:] = env.data.qpos
        d.mocap_pos[:], d.mocap_quat[:] = env.data.mocap_pos, env.data.mocap_quat
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        quat = np.empty((m.ngeom, 4))
        for g in range(m.ngeom):
            mujoco.mju_mat2Quat(quat[g], d.geom_xmat[g])
        self.pos.append(d.geom_xpos.copy())
        self.quat.append(quat)
        self.tcp.append(d.site_xpos[self.tcp_site].copy())
        self.contacts.append(np.array([d.contact.pos[i] for i in self.touching.pairs()]).reshape(-1, 3))
        steps = int(env.contact_steps)
        self.contact_step.append(steps > self._contact_steps)
        self._contact_steps = steps


def _roles(env) -> list[str]:
    """Each geom's role in the picture (EpisodeTrace.role)."""
    m, h = env.model, env.handles
    seen, branch = env.contacts.seen_branch, env.contacts.geom_branch  # the contract's geom -> branch index
    used = len(env.scene.layout.branches)
    row = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "row")
    role, arm = [], set(h.arm_geoms.tolist())
    for g in range(m.ngeom):
        b = int(branch[g])
        if g in arm:
            role.append("arm")
        elif g in (h.fruit_geom, h.stem_geom):
            role.append("fruit")
        elif b >= 0:
            role.append("hidden" if b >= used else "seen" if seen[b] else "unseen")
        elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE:
            role.append("ground")
        else:
            role.append("row" if m.geom_bodyid[g] == row else "other")
    return role


def trace_episode(runner: EpisodeRunner, index: int, seed: int, title: str = "") -> EpisodeTrace:
    """Run episode `index` on env seed `seed` with the runner, recording every control step."""
    env = runner.env
    obs = runner.begin(index, seed)
    rec = _Recorder(env)
    rec.snap()
    while not runner.done:
        obs = runner.observe(*env.step(runner.act(obs)))
        rec.snap()
    record = runner.finish()
    m = env.model
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}" for g in range(m.ngeom)]
    dt = env.config.control_dt
    return EpisodeTrace(
        geom_type=m.geom_type.copy(),
        geom_size=m.geom_size.copy(),
        geom_rgba=m.geom_rgba.copy(),
        role=_roles(env),
        names=names,
        pos=np.array(rec.pos),
        quat=np.array(rec.quat),
        tcp=np.array(rec.tcp),
        time=np.arange(len(rec.pos)) * dt,
        contact_step=np.array(rec.contact_step),
        contacts=rec.contacts,
        cut_point=np.asarray(env.data.site_xpos[env.handles.cut_site], float).copy(),
        record=record,
        title=title,
    )


def trace_run_episode(run_dir: Path | str, episode: int) -> EpisodeTrace:
    """Re-run episode `episode` (its index in the run) of a run directory and check it against the record."""
    res = load_results(run_dir)
    if not res["episodes_detail"]:
        raise ValueError(f"{Path(run_dir) / 'results.json'}: the run has no episodes")
    rows = {int(r["index"]): r for r in res["episodes_detail"]}
    if episode not in rows:
        raise ValueError(f"episode {episode}: the run {run_dir} has episodes 0..{len(rows) - 1}")
    want = EpisodeRecord.from_json(rows[episode])
    world = results_world(res)
    runner = EpisodeRunner(res["policy_spec"], res["mix"], world=world)
    where = f" · world {world.name}" if world is not None else ""
    title = f"{res['policy']} · {res['mix']} mix{where} · episode {episode} · env seed {want.seed}"
    trace = trace_episode(runner, episode, want.seed, title)
    got = trace.record
    bad = [f"{k} {getattr(want, k)!r} -> {getattr(got, k)!r}" for k in CHECKED if getattr(want, k) != getattr(got, k)]
    if bad:
        raise ValueError(
            f"episode {episode} of {run_dir} re-ran differently ({'; '.join(bad)}): the code or the policy "
            "changed since the run; evaluate again (python -m eval) and replay that"
        )
    return trace
