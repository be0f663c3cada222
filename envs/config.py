"""Validated configuration of the picking environment, loadable from YAML."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from envs.scene.sampler import MIXES, check_mix

DEG = np.pi / 180


def check_number(name: str, value: Any, lo: float, hi: float, *, lo_open: bool = False, integer: bool = False) -> None:
    """A finite number (an int with `integer`) in [lo, hi] (or (lo, hi]); otherwise a ValueError
    naming the field and range."""
    ok = isinstance(value, int if integer else (int, float)) and not isinstance(value, bool) and np.isfinite(value)
    ok = ok and (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        left = "(" if lo_open else "["
        kind = "an integer" if integer else "a number"
        raise ValueError(f"config field {name!r} = {value!r}, expected {kind} in {left}{lo}, {hi}]")


def dataclass_from_dict(cls: type, raw: Any, sub: dict[str, type], what: str) -> Any:
    """Instantiate dataclass `cls` from a mapping, with nested mappings for the fields in `sub`;
    unknown keys and non-mappings raise ValueError naming the field (`what` prefixes messages)."""
    if not isinstance(raw, dict):
        raise ValueError(f"{what} must be a mapping, got {type(raw).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    for key, value in raw.items():
        if key not in names:
            raise ValueError(f"unknown {what} field {key!r}, expected one of {sorted(names)}")
        if key in sub:
            if not isinstance(value, dict):
                raise ValueError(f"{what} field {key!r} must be a mapping")
            fields = {f.name for f in dataclasses.fields(sub[key])}
            bad = [k for k in value if k not in fields]
            if bad:
                raise ValueError(f"unknown {what} field '{key}.{bad[0]}', expected one of {sorted(fields)}")
            value = sub[key](**value)
        kwargs[key] = value
    return cls(**kwargs)


@dataclass
class VisionConfig:
    """The depth camera's report of the target: per-episode bias, per-step jitter and dropouts."""

    position_noise: float = 0.003  # m, std of the per-episode bias of the cut point
    axis_noise: float = 2.0 * DEG  # rad, std of the fruit-axis error
    roll_noise: float = 3.0 * DEG  # rad, std of the stem-direction (roll) error
    jitter: float = 0.3  # per-step jitter as a fraction of the bias std
    dropout: float = 0.05  # probability a control step has no detection (last one is held)
    #: probability that the stem is hidden for the episode and its direction is unknown
    #: (the paper's 11.25 % failure cause); 0 by default so that success measures reaching.
    stem_hidden: float = 0.0
    #: how much an occluded view raises the dropout probability:
    #: p = min(dropout_max, dropout * (1 + dropout_occlusion_gain * occlusion.view))
    dropout_occlusion_gain: float = 2.0
    dropout_max: float = 0.95  # cap of the per-step dropout probability

    def validate(self) -> None:
        """Raise ValueError naming the first field outside its range."""
        check_number("vision.position_noise", self.position_noise, 0, 0.1)
        check_number("vision.axis_noise", self.axis_noise, 0, 0.5)
        check_number("vision.roll_noise", self.roll_noise, 0, 0.8)
        check_number("vision.jitter", self.jitter, 0, 2)
        check_number("vision.dropout", self.dropout, 0, 0.9)
        check_number("vision.stem_hidden", self.stem_hidden, 0, 1)
        check_number("vision.dropout_occlusion_gain", self.dropout_occlusion_gain, 0, 100)
        check_number("vision.dropout_max", self.dropout_max, 0, 1)

    @classmethod
    def perfect(cls) -> "VisionConfig":
        """No noise and no dropouts (for tests and hand-built scenes)."""
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@dataclass
class RewardConfig:
    """Weights of the reward terms; the reward is their plain sum (every term is in info). The
    progress potential is -(potential_position * position error + potential_axis * axis error +
    potential_roll * roll error + potential_joint * joint distance to the true IK goal, each joint
    scaled by envs.picking.JOINT_WEIGHT)."""

    progress: float = 5.0  # times the change of the progress potential
    collision: float = -0.5  # per control step with any arm-branch contact
    hard_collision: float = -5.0  # once, when a hard collision ends the episode
    energy: float = -0.01  # per joule of motor work
    success: float = 10.0  # once, on the step that reaches the cut pose
    time: float = -0.01  # per control step
    potential_position: float = 2.0  # per m of TCP to cut point
    potential_axis: float = 0.3  # per rad of tool axis to fruit axis
    potential_roll: float = 0.3  # per rad of claw roll to the stem
    potential_joint: float = 0.5  # per unit of weighted joint distance to the true IK goal

    def validate(self) -> None:
        """Raise ValueError naming the first weight outside its range."""
        check_number("reward.progress", self.progress, 0, 1e3)
        for name in ("potential_position", "potential_axis", "potential_roll", "potential_joint"):
            check_number(f"reward.{name}", getattr(self, name), 0, 1e3)
        for name in ("collision", "hard_collision", "energy", "time"):
            check_number(f"reward.{name}", getattr(self, name), -1e3, 0)
        check_number("reward.success", self.success, 0, 1e4)


#: The living orchard's choice fields (issue 16) and their values; the first of each is v0's.
LIVING_CHOICES = {
    "branches": ("rigid", "compliant"),
    "wind": ("calm", "breeze", "windy"),
    "detection": ("reset", "live"),
    "contact": ("strict", "gentle"),
}


#: Named sets of fields: `gym.make(id, preset="living")` (fields given beside it win). "living": the
#: living orchard of issue 16, everything on, at the living mix (docs/living.md).
PRESETS: dict[str, dict[str, Any]] = {
    "living": {"branches": "compliant", "wind": "windy", "detection": "live", "contact": "gentle", "mix": "living"},
}


def world_fields(name: str) -> dict[str, Any]:
    """The PickConfig fields a world names: a preset of PRESETS, else a YAML file of fields (a "preset"
    key allowed, left for from_dict to expand). ValueError, one line naming the world: unknown preset
    and no such file, a file that cannot be read, not YAML, not a mapping."""
    if name in PRESETS:
        return dict(PRESETS[name])
    path = Path(name)
    if not path.exists():
        raise ValueError(
            f"unknown world {name!r}: expected a preset ({', '.join(sorted(PRESETS))}) "
            "or a YAML file of PickConfig fields"
        )
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"world {name}: cannot read it ({getattr(e, 'strerror', None) or e})") from None
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ValueError(f"world {name}: not valid YAML ({' '.join(str(e).split())})") from None
    raw = {} if raw is None else raw
    if not isinstance(raw, dict):
        raise ValueError(f"world {name}: expected a mapping of PickConfig fields, got {type(raw).__name__}")
    return raw


def expand_preset(raw: dict[str, Any]) -> dict[str, Any]:
    """`raw` with a "preset" key replaced by its fields (the other keys of raw on top)."""
    if "preset" not in raw:
        return raw
    raw = dict(raw)
    name = raw.pop("preset")
    if name not in PRESETS:
        raise ValueError(f"config field 'preset' = {name!r}, expected one of {sorted(PRESETS)}")
    return {**PRESETS[name], **raw}


@dataclass
class PickConfig:
    """Options of DragonFruitPick-v0. Angles in rad, lengths in m, times in s."""

    control_dt: float = 0.1  # s per step() (one policy action)
    physics_dt: float = 0.004  # s; 25 substeps per control step: stable with these servos, 1.7x faster than 2 ms
    max_steps: int = 150  # control steps per episode; 15 s: room for a detour around branches
    #: largest change of the joint target per control step (rad, J2 in m); actions in [-1, 1]
    #: scale it, values outside are clipped.
    action_step: tuple[float, ...] = (0.1, 0.03, 0.1, 0.1, 0.1, 0.1)
    #: occlusion mix of the sampled scenes: a name in envs.scene.sampler.MIXES or weights per
    #: bucket (none / partial / heavy) that sum to 1
    mix: dict[str, float] | str = "default"
    position_tolerance: float = 0.015  # m: TCP to cut point
    axis_tolerance: float = 15 * DEG  # rad: tool axis to fruit axis
    roll_tolerance: float = 20 * DEG  # rad: claws to stem, modulo the claws' 90 deg symmetry
    hard_contact_force: float = 40.0  # N: a contact pushing harder than this damages the branch
    #: "rigid" (v0's still life) or "compliant": each cladode sways on spring hinges (the living
    #: orchard, envs.scene.compliance; DragonFruitPick-v1 only)
    branches: str = "rigid"
    #: gust preset on compliant cladodes: "calm", "breeze" or "windy" (envs.scene.compliance.WIND_PRESETS)
    wind: str = "calm"
    #: "reset": the camera detects the branches once, at reset; "live": every control step from the
    #: current geometry (the arm and the branches occlude), one frame late
    detection: str = "reset"
    #: "strict": any contact blocks success and is penalized, one over hard_contact_force ends the
    #: episode; "gentle": a cladode may be pushed up to bruise_force freely, a harder push (a bruise)
    #: blocks success and is penalized as a strict contact, touching the fruit ends the episode
    contact: str = "strict"
    bruise_force: float = 15.0  # N: the gentle rule's limit of a push on a cladode (docs/living.md)
    vision: VisionConfig = field(default_factory=VisionConfig)  # the camera model (VisionConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)  # reward weights (RewardConfig)

    def validate(self) -> "PickConfig":
        """Check every field (and the nested vision and reward configs); returns self, ValueError naming the bad one."""
        check_number("physics_dt", self.physics_dt, 1e-4, 0.01)
        check_number("control_dt", self.control_dt, self.physics_dt, 1.0)
        ratio = self.control_dt / self.physics_dt
        if abs(ratio - round(ratio)) > 1e-6:
            raise ValueError(
                f"config field 'control_dt' = {self.control_dt} must be a whole multiple of "
                f"physics_dt = {self.physics_dt}"
            )
        if (
            not isinstance(self.max_steps, int)
            or isinstance(self.max_steps, bool)
            or not 1 <= self.max_steps <= 100_000
        ):
            raise ValueError(f"config field 'max_steps' = {self.max_steps!r}, expected an integer in [1, 100000]")
        step = np.asarray(self.action_step, dtype=float) if np.ndim(self.action_step) == 1 else None
        if step is None or step.shape != (6,) or not np.all(np.isfinite(step)) or np.any(step <= 0) or np.any(step > 1):
            raise ValueError(f"config field 'action_step' = {self.action_step!r}, expected 6 numbers in (0, 1]")
        self.action_step = tuple(float(x) for x in step)
        if isinstance(self.mix, str):
            if self.mix not in MIXES:
                raise ValueError(f"config field 'mix' = {self.mix!r}, expected one of {sorted(MIXES)} or a dict")
        else:
            try:
                check_mix(self.mix)
            except ValueError as e:
                raise ValueError(f"config field 'mix': {e}") from None
        check_number("position_tolerance", self.position_tolerance, 0, 0.2, lo_open=True)
        check_number("axis_tolerance", self.axis_tolerance, 0, np.pi / 2, lo_open=True)
        check_number("roll_tolerance", self.roll_tolerance, 0, np.pi / 4, lo_open=True)
        check_number("hard_contact_force", self.hard_contact_force, 0, 1e5, lo_open=True)
        for name, allowed in LIVING_CHOICES.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"config field {name!r} = {getattr(self, name)!r}, expected one of {list(allowed)}")
        if self.mix_weights.get("enclosed", 0) > 0 and not (self.branches == "compliant" and self.contact == "gentle"):
            raise ValueError(
                f"config field 'mix' = {self.mix!r} has enclosed scenes, which need branches='compliant' and "
                f"contact='gentle' (got {self.branches!r}, {self.contact!r}): preset='living' sets them all"
            )
        if self.wind != "calm" and self.branches != "compliant":
            raise ValueError(
                f"config field 'wind' = {self.wind!r} needs branches='compliant' (rigid branches cannot sway)"
            )
        check_number("bruise_force", self.bruise_force, 0, 1e5, lo_open=True)
        if self.contact == "gentle" and self.bruise_force > self.hard_contact_force:
            raise ValueError(
                f"config field 'bruise_force' = {self.bruise_force!r} is above hard_contact_force = "
                f"{self.hard_contact_force!r}: the gentle rule cannot allow a harder push than the strict one"
            )
        self.vision.validate()
        self.reward.validate()
        return self

    @property
    def living(self) -> bool:
        """Any living-orchard option away from v0's still life (DragonFruitPick-v1 only)."""
        return any(getattr(self, name) != allowed[0] for name, allowed in LIVING_CHOICES.items())

    @property
    def mix_weights(self) -> dict[str, float]:
        """The occlusion mix as bucket -> weight (a named MIXES entry or the weights given)."""
        return dict(MIXES[self.mix]) if isinstance(self.mix, str) else dict(self.mix)

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> "PickConfig":
        """Build and validate from a plain dict (unknown keys are errors; "preset" expands to PRESETS')."""
        if isinstance(raw, dict):
            raw = expand_preset(raw)
        return dataclass_from_dict(cls, raw, {"vision": VisionConfig, "reward": RewardConfig}, "config").validate()

    @classmethod
    def with_fields(cls, config: "PickConfig | dict | None", fields: dict[str, Any]) -> "PickConfig":
        """`config` (a PickConfig, a dict of its fields, or None for the defaults) with `fields` on top,
        validated as from_dict validates: how gym.make's keyword arguments reach the env. A nested
        `vision` or `reward` mapping in `fields` updates only the keys it names; a VisionConfig or
        RewardConfig replaces the whole."""
        if config is not None and not isinstance(config, (cls, dict)):
            raise ValueError(f"config must be a PickConfig or a dict, got {type(config).__name__}")
        if not fields and isinstance(config, cls):
            return config.validate()
        raw = dataclasses.asdict(config) if isinstance(config, cls) else expand_preset(dict(config or {}))
        for key, value in expand_preset(dict(fields)).items():
            if isinstance(value, (VisionConfig, RewardConfig)):
                value = dataclasses.asdict(value)
            nested = key in ("vision", "reward") and isinstance(raw.get(key), dict) and isinstance(value, dict)
            raw[key] = {**raw[key], **value} if nested else value
        return cls.from_dict(raw)

    @classmethod
    def from_yaml(cls, path: str | Path) -> "PickConfig":
        """Load and validate a YAML file of PickConfig fields; ValueError for bad YAML or a bad field."""
        try:
            raw = yaml.safe_load(Path(path).read_text())
        except yaml.YAMLError as e:
            raise ValueError(f"{path}: not valid YAML: {e}") from None
        return cls.from_dict(raw or {})


def world_config(fields: dict[str, Any], mix: Any = None) -> PickConfig:
    """A world's PickConfig: its fields (world_fields; a "preset" key expands) with `mix` on top (None:
    the world's own mix, else "default"), validated. The one rule eval's env and the deployment twin
    share, so both sides of a deployment check draw the same scene."""
    return PickConfig.from_dict({**fields, **({} if mix is None else {"mix": mix})})
