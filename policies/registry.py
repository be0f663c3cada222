"""Policies by name: the built-in baselines, the shipped zoo and trained policy files.

    make_policy("scripted")                   the paper's pipeline (policies.scripted)
    make_policy("rrt_connect")                OMPL RRT-Connect baseline (policies.planner)
    make_policy("rrt_connect_checked")        the same planner cutting corners where that is clear
                                              (the base of the shielded residual, for ablations)
    make_policy("rrt_connect_replan")         RRT-Connect re-planning when what the camera sees changes,
                                              each plan's time paid holding the arm (policies.planner)
    make_policy("via_random32")               planner-free: straight, or one of 32 uniform via-points
                                              (policies.viapoint; also via_random8, via_random2048)
    make_policy("<zoo name>")                 policies/zoo/<zoo name>/policy.npz
    make_policy("path/to/policy.npz")         a trained policy file (policies.learned.load_policy)
    make_policy("proposal_ppo8+push")         a planner-free proposal policy that, where none of its
                                              candidates keeps clear, pushes straight through where
                                              the contact rule allows it (the living orchard's
                                              gentle rule) instead of holding
    make_policy("proposal_ppo8+refine")       the same with later decisions, one per control step
                                              (policies.via_refine): shorter paths, and variations of
                                              the proposals where none kept clear

The planner and the loader are imported only when asked for, so that the registry (and the scripted
baseline) works on a machine without OMPL or torch.

Errors: an unknown name is a ValueError that lists the known names; a policy file that does not exist
is a `PolicyFileNotFoundError` (a FileNotFoundError) naming the path; a corrupt file is the loader's
ValueError; a policy whose module cannot be imported is a `PolicyUnavailableError`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from policies.base import Policy

ZOO_DIR = Path(__file__).resolve().parent / "zoo"
ZOO_FILE = "policy.npz"


class PolicyFileNotFoundError(FileNotFoundError):
    """A policy file (or zoo entry) that should exist does not."""

    def __init__(self, path: Path | str, what: str = "policy file"):
        self.path = str(path)
        super().__init__(f"{what} not found: {self.path}")

    def __str__(self) -> str:  # FileNotFoundError's own str is "[Errno None] None: None" without errno
        return self.args[0]


class PolicyUnavailableError(RuntimeError):
    """A known policy whose implementation cannot be imported here (missing module or dependency)."""


def _scripted() -> Policy:
    from policies.scripted import ScriptedPolicy

    return ScriptedPolicy()


def _rrt_connect(rule: str, plans: int = 1) -> Callable[[], Policy]:
    def make() -> Policy:
        try:
            from policies.planner import RRTConnectPolicy
        except ImportError as e:
            raise PolicyUnavailableError(f"policy 'rrt_connect' is unavailable: {e}") from e
        return RRTConnectPolicy.with_corners(rule, plans=plans)

    return make


def _rrt_connect_replan() -> Policy:
    try:
        from policies.planner import ReplanningRRTPolicy
    except ImportError as e:
        raise PolicyUnavailableError(f"policy 'rrt_connect_replan' is unavailable: {e}") from e
    return ReplanningRRTPolicy()


def _via_random(k: int) -> Callable[[], Policy]:
    def make() -> Policy:
        from policies.viapoint import ViaPointPolicy

        return ViaPointPolicy(k)

    return make


def _blend_random(k: int) -> Callable[[], Policy]:
    def make() -> Policy:
        from policies.proposals import ProposalPolicy, uniform_proposals

        return ProposalPolicy(uniform_proposals, k, f"blend_random{k}")

    return make


BUILTINS: dict[str, Callable[[], Policy]] = {
    "scripted": _scripted,
    "rrt_connect": _rrt_connect("strict"),
    "rrt_connect_checked": _rrt_connect("checked"),
    # on v1's living orchard: re-plans when what the camera sees changes, paying each plan's time
    "rrt_connect_replan": _rrt_connect_replan,
    # the fastest of 4 attempts (MoveIt's num_planning_attempts = 4): a stronger planner, for ablations
    "rrt_connect_best4": _rrt_connect("strict", 4),
    "rrt_connect_checked_best4": _rrt_connect("checked", 4),
    # planner-free: the straight line or the fastest clear one of K uniform via-points (policies.viapoint)
    "via_random8": _via_random(8),
    "via_random32": _via_random(32),
    "via_random2048": _via_random(2048),
    # on v1: the straight line or the fastest clear of K uniform (via-point, switch) candidates, blended
    # through the via-point (policies.proposals): the reference of the learned proposer
    "blend_random8": _blend_random(8),
    "blend_random32": _blend_random(32),
    "blend_random2048": _blend_random(2048),
}


def zoo_entries() -> list[str]:
    """Names of the shipped policies: directories of policies/zoo/ that hold a policy.npz."""
    if not ZOO_DIR.is_dir():
        return []
    return sorted(p.name for p in ZOO_DIR.iterdir() if p.is_dir() and (p / ZOO_FILE).is_file())


def known_policies() -> list[str]:
    """Built-in names first, then the zoo entries."""
    return list(BUILTINS) + [z for z in zoo_entries() if z not in BUILTINS]


def _load_file(path: Path) -> Policy:
    try:
        from policies.learned import load_policy
    except ImportError as e:
        raise PolicyUnavailableError(
            f"cannot load {path}: the policy loader policies.learned is unavailable: {e}"
        ) from e
    return load_policy(path)


def resolve(spec: str) -> tuple[str, Path | None]:
    """('builtin', None) or ('file', path) for a spec, raising the errors of `make_policy`."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"policy spec must be a non-empty string, got {spec!r}")
    spec = spec.strip()
    if spec in BUILTINS:
        return "builtin", None
    zoo = ZOO_DIR / spec / ZOO_FILE
    if "/" not in spec and "\\" not in spec and not spec.endswith(".npz"):
        if zoo.is_file():
            return "file", zoo
        if (ZOO_DIR / spec).is_dir():
            raise PolicyFileNotFoundError(zoo, what=f"zoo entry {spec!r} has no {ZOO_FILE}")
        if not Path(spec).exists():
            raise ValueError(
                f"unknown policy {spec!r}; known policies: {', '.join(known_policies())} (or a path to a .npz file)"
            )
    path = Path(spec).expanduser()
    if path.is_dir():
        path = path / ZOO_FILE
    if not path.exists():
        raise PolicyFileNotFoundError(path)
    if path.suffix != ".npz":
        raise ValueError(f"{path}: not a .npz policy file")
    return "file", path


#: A spec ending so is the planner-free proposal policy it names with the push fallback: where none of
#: its candidates keeps clear it drives straight to the goal, pushing the cladodes in the way aside
#: (where the view's contact rule is the living orchard's gentle one; under the strict rule it holds) instead
#: of giving up.
PUSH_SUFFIX = "+push"
#: A spec ending so is the planner-free proposal policy it names with later decisions, one per control
#: step (policies.via_refine.REFINE): polish rounds shorten the running via-point path, rescue rounds try
#: variations of the proposals where none kept clear (with PUSH_SUFFIX, where the view allows pushing, it
#: pushes at once instead of rescuing).
REFINE_SUFFIX = "+refine"
SUFFIXES = (PUSH_SUFFIX, REFINE_SUFFIX)


def _base_spec(spec: str) -> tuple[str, list[str]]:
    """(the spec without its suffixes, the suffixes in SUFFIXES' order, whatever the order written)."""
    spec = spec.strip() if isinstance(spec, str) else spec
    found: list[str] = []
    while isinstance(spec, str) and (end := next((x for x in SUFFIXES if spec.endswith(x)), None)):
        if end in found:
            raise ValueError(f"policy spec {spec + ''.join(found)!r} repeats {end!r}")
        spec, found = spec[: -len(end)], [end] + found
    return spec, sorted(found, key=SUFFIXES.index)


def make_policy(spec: str) -> Policy:
    """A fresh policy for `spec`: a built-in name, a zoo name or a path to a .npz file, optionally with
    PUSH_SUFFIX and REFINE_SUFFIX (see module doc)."""
    base, suffixes = _base_spec(spec)
    kind, path = resolve(base)
    policy = BUILTINS[base.strip()]() if kind == "builtin" else _load_file(path)
    proposal = getattr(policy, "via", None) or policy  # a learned via policy holds its ProposalPolicy
    for suffix in suffixes:
        if not hasattr(proposal, "push"):
            raise ValueError(f"{spec!r}: {suffix} needs a planner-free proposal policy, {base!r} is not one")
        if suffix == PUSH_SUFFIX:
            proposal.push = True
            policy.name = f"{policy.name}_push"
        else:
            from policies.via_refine import REFINE

            proposal.refine = REFINE
            policy.name = f"{policy.name}_refine"
    return policy


def policy_label(spec: str) -> str:
    """A short, file-name-safe label for a spec: the name itself, a zoo entry's name, a file's stem
    (the directory's name for a `.../<name>/policy.npz`)."""
    spec, suffixes = _base_spec(spec)
    if suffixes:
        return policy_label(spec) + "".join("_" + x[1:] for x in suffixes)
    if spec in BUILTINS or (ZOO_DIR / spec / ZOO_FILE).is_file() and "/" not in spec:
        label = spec
    else:
        p = Path(spec)
        if p.is_dir():
            label = p.name
        elif p.name == ZOO_FILE and p.parent.name:
            label = p.parent.name
        else:
            label = p.stem
    safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in label).strip(".")
    return safe or "policy"
