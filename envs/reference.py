"""The environment's reference, generated from the code: observation (OBS_LAYOUT), action, reward
terms and weights, episode end, info keys, every config field with its default and comment, reset
options and the version history. Per version: DragonFruitPickEnv's class docstring and docs/env.md
(v0), DragonFruitPickV1Env's and docs/env_v1.md (v1); tests/envs/test_reference.py fails when any
drifts from what this generates.

    python -m envs.reference --write     rewrite the documents and the class docstrings
    python -m envs.reference --check     exit 1 if any differs
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import re
import sys
import textwrap
from pathlib import Path

import numpy as np

from envs import ENV_IDS
from envs.config import DEG, PickConfig, RewardConfig, VisionConfig
from envs.detections import N_NEAREST
from envs.observation import LAYOUTS
from envs.picking import INFO_KEYS, JOINT_WEIGHT, REWARD_TERMS
from envs.robot import params as P
from envs.task import OBS_BOUND, RESET_OPTIONS

ROOT = Path(__file__).resolve().parent.parent
DOC_PATHS = {"v0": ROOT / "docs" / "env.md", "v1": ROOT / "docs" / "env_v1.md"}
DOC_PATH = DOC_PATHS["v0"]
ENV_SOURCE = Path(__file__).resolve().parent / "picking.py"
CLASSES = {"v0": "DragonFruitPickEnv", "v1": "DragonFruitPickV1Env"}
_BASES = {"v0": "gym.Env", "v1": "DragonFruitPickEnv"}


def summary(version: str = "v0") -> str:
    """The reference's first line for an env version."""
    return f"{ENV_IDS[version]}: reach the fruit's V-cut pose past randomized occluding branches."


SUMMARY = summary()
#: The joints in the paper's order (DESIGN.md, The robot).
JOINTS = (
    "base yaw (z)",
    "lift (prismatic, z)",
    "roll of the arm",
    "shoulder pitch",
    "elbow pitch",
    "cutter roll (tool axis)",
)
#: (version, what changed)
VERSIONS = (
    ("v0", "first version: the observation of OBS_LAYOUT, the rewards and the success test above."),
    (
        "v1",
        f"v0 plus the camera's detections (OBS_LAYOUT_V1): the fruit body and the {N_NEAREST} detected cladodes "
        "nearest to the arm as geometry (envs.detections); the camera's joint goal is the exact IK of its pose "
        "(solved once per episode for the biased pose, first order only in the per-step jitter; v0's lands up to "
        "tens of mm off) with J6 the claw-equivalent nearest the arm's; actions, rewards, success test and scenes "
        "as v0's. Options of the living orchard (issue 16; defaults leave v1 as above): `branches='compliant'` "
        "(cladodes sway on spring hinges and the fruit rides on its parent), `wind` (seeded gusts), `detection='live'` "
        "(the camera detects every step), `contact='gentle'` (pushes on cladodes below `bruise_force` are allowed); "
        "docs/living.md.",
    ),
)
_FIELD = re.compile(r"^    (\w+): [^=]+?=\s*(.+?)(?:\s+#\s*(.*))?$")


def md_table(header: tuple[str, ...], rows: list[tuple[str, ...]]) -> list[str]:
    """A Markdown table's lines."""
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    return out + ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]


def _num(x: object) -> str:
    if isinstance(x, float):
        return f"{x:.6g}"
    if isinstance(x, tuple):
        return "(" + ", ".join(_num(v) for v in x) + ")"
    return repr(x) if isinstance(x, str) else str(x)


def field_docs(cls: type) -> dict[str, tuple[str, str]]:
    """Per dataclass field: (default as written in the source, its comment: the `#:` lines above
    and the trailing `#` one). A field without a comment is a ValueError naming it."""
    out: dict[str, tuple[str, str]] = {}
    pending: list[str] = []
    for line in textwrap.dedent(inspect.getsource(cls)).splitlines():
        s = line.strip()
        if s.startswith("#:"):
            pending.append(s[2:].strip())
            continue
        m = _FIELD.match(line)
        if m:
            name, expr, trailing = m.groups()
            out[name] = (expr, " ".join(pending + ([trailing] if trailing else [])))
        pending = [] if not s.startswith("#") else pending
    for f in dataclasses.fields(cls):
        if f.name not in out or not out[f.name][1]:
            raise ValueError(f"config field {cls.__name__}.{f.name} has no comment: the reference needs one")
    return out


def config_rows(cls: type, prefix: str = "") -> list[tuple[str, str, str]]:
    """(`field`, default, meaning) per field of a config dataclass, from its source and comments."""
    docs, default = field_docs(cls), cls()
    rows = []
    for f in dataclasses.fields(cls):
        expr, text = docs[f.name]
        value = getattr(default, f.name)
        if dataclasses.is_dataclass(value):
            rows.append((f"`{prefix}{f.name}`", f"`{type(value).__name__}()`", text))
            continue
        shown = _num(value)
        if "DEG" in expr:
            shown = f"{expr} = {value:.6g}"
            assert np.isclose(value, eval(expr, {"DEG": DEG}))  # noqa: S307 (our own source)
        rows.append((f"`{prefix}{f.name}`", f"`{shown}`", text))
    return rows


def reference(version: str = "v0") -> str:
    """The reference text of an env version: its class docstring, and its document's body."""
    cfg, w = PickConfig(), RewardConfig()
    layout = LAYOUTS[version]
    obs_dim = sum(size for _, size, *_ in layout)
    layout_name = "OBS_LAYOUT" if version == "v0" else "OBS_LAYOUT_V1"
    L = [summary(version), ""]
    L += ["## Action Space", ""]
    L += [
        f"`Box(-1, 1, ({P.N_JOINTS},), float32)`: a step of the joint target per control period "
        f"(`control_dt` = {cfg.control_dt} s).",
        "envs.task.joint_target: q_cmd = clip(q_cmd + clip(a, -1, 1) * action_step,",
        "joint range). Values outside [-1, 1] are clipped; a non-finite value is a ValueError naming the joint.",
        "The lower controller runs to q_cmd with the trapezoid motion law.",
        "",
    ]
    rows = []
    for j, (name, what) in enumerate(zip(P.JOINT_NAMES, JOINTS)):
        unit = "m" if P.PRISMATIC[j] else "rad"
        rows.append(
            (
                str(j),
                f"{name.upper()} {what}",
                "-1",
                "1",
                f"{cfg.action_step[j]:g} {unit}",
                f"{P.JOINT_LOWER[j]:.4g} .. {P.JOINT_UPPER[j]:.4g} {unit}",
            )
        )
    L += md_table(("Num", "Joint target step of", "Min", "Max", "Step at 1 (`action_step`)", "Joint range"), rows) + [
        ""
    ]
    L += [
        "## Observation Space",
        "",
        f"`Box(-{OBS_BOUND:g}, {OBS_BOUND:g}, ({obs_dim},), float32)` (envs.task.OBS_BOUND; values are clipped to it).",
        "",
    ]
    L += [
        f"Only what the real robot knows; envs.observation.{layout_name}, `obs_slice(name, {layout_name})` gives "
        "the indices.",
        "",
    ]
    rows, i = [], 0
    for name, size, meaning, unit, scaling in layout:
        rows.append((f"{i}" if size == 1 else f"{i}-{i + size - 1}", f"`{name}`", meaning, unit, scaling))
        i += size
    L += md_table(("Num", "Name", "Observation", "Unit", "Scaling"), rows) + [""]
    L += [
        "## Rewards",
        "",
        "The reward is the plain sum of the terms (`info['reward_terms']`); weights are `RewardConfig` fields.",
        "",
    ]
    L += md_table(
        ("Term", "Weight (default)", "Paid"),
        [(f"`{t}`", f"`reward.{f}` = {getattr(w, f):g}", when) for t, f, when in REWARD_TERMS],
    ) + [""]
    L += [
        "Progress potential: phi = -(potential_position * position error [m] + potential_axis * axis error [rad]",
        "+ potential_roll * roll error [rad] + potential_joint * |(q - q_goal) * JOINT_WEIGHT|), JOINT_WEIGHT = "
        f"{_num(tuple(JOINT_WEIGHT.tolist()))},",
        f"defaults {w.potential_position:g} / {w.potential_axis:g} / {w.potential_roll:g} / {w.potential_joint:g}, "
        "against the true cut pose and its IK joints.",
        "",
    ]
    L += ["## Episode End", "", "### Termination", ""]
    L += [
        "Success (envs.task.is_success, checked after each control period): the TCP within `position_tolerance`,",
        "`axis_tolerance` and `roll_tolerance` of the true cut pose and no arm contact during the period. Or a",
        "hard collision: a contact whose normal force exceeds `hard_contact_force` (envs.task.ArmContacts).",
        "With `contact='gentle'` (v1's living orchard), pushes on a cladode of at most `bruise_force` do not block",
        "success and are free; a harder one (a bruise) blocks and pays as a strict contact; any contact with the fruit",
        "body ends the episode as a hard collision.",
        "",
        "### Truncation",
        "",
        f"After `max_steps` = {cfg.max_steps} steps ({cfg.max_steps * cfg.control_dt:g} s) without termination.",
        "",
    ]
    L += ["## Info", "", "reset() and step() return the same keys.", ""]
    L += md_table(("Key", "Type", "Meaning"), [(f"`{k}`", t, m) for k, t, m in INFO_KEYS]) + [""]
    L += [
        "## Arguments",
        "",
        "`DragonFruitPickEnv(config, **fields)`: a `PickConfig` or a dict of its fields (envs.config, loadable",
        'from YAML), with keyword fields on top: `gym.make(id, mix="heavy", vision={"dropout": 0.1})`',
        "(a nested mapping updates the keys it names). Unknown fields and values out of range are ValueErrors",
        "naming the field. Angles in rad, lengths in m, times in s.",
        "",
        f"Two horizons, both {PickConfig.max_steps} steps by default: the config's `max_steps` (the env truncates",
        "there, and `time_left` in the observation counts toward it) and the spec's `max_episode_steps`",
        "(gym.make's TimeLimit on top). `gym.make(id, max_episode_steps=N)` cuts episodes at N; `max_steps=N`",
        "shortens both; a longer episode needs both (`gym.make(id, max_steps=N, max_episode_steps=N)`), or",
        "TimeLimit still cuts at the spec's. `gym.make_vec` has no TimeLimit: a `max_episode_steps` other than",
        "the spec's sets `max_steps`.",
        "",
    ]
    rows = config_rows(PickConfig) + config_rows(VisionConfig, "vision.") + config_rows(RewardConfig, "reward.")
    L += md_table(("Field", "Default", "Meaning"), rows) + [""]
    L += [
        "## Reset Options",
        "",
        "`reset(seed=..., options={...})`; an unknown key is a ValueError. envs.task.World.reset draws the episode.",
        "",
    ]
    L += md_table(("Key", "Type", "Meaning"), [(f"`{k}`", t, m) for k, t, m in RESET_OPTIONS]) + [""]
    L += [
        "Every episode attribute exists after `__init__`; step() or reading episode state before the first reset() "
        "is a RuntimeError.",
        "",
    ]
    L += ["## Version History", ""] + [f"* {v}: {text}" for v, text in VERSIONS]
    return "\n".join(L)


def markdown(version: str = "v0") -> str:
    """The version's document (docs/env.md for v0): a title and the reference."""
    head = [
        f"# {ENV_IDS[version]}",
        "",
        "<!-- generated by `python -m envs.reference --write` from the code; "
        "tests/envs/test_reference.py checks it -->",
        "",
    ]
    return "\n".join(head) + "\n" + reference(version).split("\n", 2)[2] + "\n"


def docstring_source(text: str) -> str:
    """The class docstring as it stands in picking.py (indented, between triple quotes)."""
    if '"""' in text or "\\" in text:
        raise ValueError("the reference cannot hold triple quotes or backslashes")
    body = "\n".join(("    " + line) if line else "" for line in text.split("\n")[1:])
    return f'    """{text.split(chr(10))[0]}\n{body}\n    """'


def _docstring_re(version: str) -> re.Pattern:
    return re.compile(rf'(class {CLASSES[version]}\({re.escape(_BASES[version])}\):\n)    """.*?"""', re.S)


def write_docstring(path: Path = ENV_SOURCE, version: str = "v0") -> bool:
    """Rewrite the version's class docstring in place; True if it changed."""
    src = path.read_text()
    new, n = _docstring_re(version).subn(lambda m: m.group(1) + docstring_source(reference(version)), src)
    if n != 1:
        raise ValueError(f"{path}: found {n} {CLASSES[version]} class docstrings, expected 1")
    if new != src:
        path.write_text(new)
    return new != src


def stale() -> list[str]:
    """The documents and class docstrings that differ from what this generates."""
    from envs import picking

    out = []
    for version, path in DOC_PATHS.items():
        if not path.exists() or path.read_text() != markdown(version):
            out.append(str(path))
        if inspect.cleandoc(getattr(picking, CLASSES[version]).__doc__ or "") != reference(version):
            out.append(f"{ENV_SOURCE} ({CLASSES[version]} docstring)")
    return out


def main(argv: list[str] | None = None) -> int:
    """CLI: --write rewrites the documents and docstrings, --check compares, --out writes v0's Markdown there."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, help="write v0's Markdown reference to this file")
    ap.add_argument("--write", action="store_true", help="rewrite docs/env.md, docs/env_v1.md and the class docstrings")
    ap.add_argument(
        "--check", action="store_true", help="exit 1 if a document or class docstring differs from the code"
    )
    args = ap.parse_args(argv)
    if args.check:
        for s in stale():
            print(f"stale: {s} (run python -m envs.reference --write)")
        return 1 if stale() else 0
    if args.write:
        for version, path in DOC_PATHS.items():
            path.write_text(markdown(version))
            changed = write_docstring(version=version)
            print(f"wrote {path}" + (f"; rewrote the {CLASSES[version]} docstring in {ENV_SOURCE}" if changed else ""))
    if args.out:
        args.out.write_text(markdown())
        print(f"wrote {args.out}")
    if not (args.write or args.out or args.check):
        print(markdown(), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
