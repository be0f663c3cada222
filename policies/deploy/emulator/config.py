"""The emulator's options and the firmware constants it keeps (docs/protocol.md has the rules)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from envs.config import PickConfig, world_config, world_fields
from envs.robot import params as P
from envs.scene.sampler import MIXES
from policies.deploy import protocol as p

N_JOINTS = P.N_JOINTS
FIRMWARE = 0x0001_0000  # "emulator 1.0"
#: Relative tolerance of the velocity and acceleration limits (docs/protocol.md, SEGMENT).
LIMIT_RTOL = 1e-4
#: Absolute tolerance of the position limits (float32 round-off of a position at a limit).
POS_ATOL = 1e-6
#: Host -> MCU message types.
HOST_TYPES = {p.MsgType.HANDSHAKE, p.MsgType.CONFIG, p.MsgType.SEGMENT, p.MsgType.STOP, p.MsgType.ESTOP,
              p.MsgType.CLEAR, p.MsgType.HEARTBEAT}  # fmt: skip
#: Applied segments kept for the report (several episodes' worth; older ones are counted, not kept).
APPLIED_LOG = 20_000
#: Stops: a SEGMENT that came before one of these in the same pass of the loop is dropped (it would be
#: overridden at once); the receive buffer never drops them (wire.urgent_type).
URGENT = (p.Stop, p.EStop)


@dataclass
class EmulatorConfig:
    """Options of the emulator (SI units; probabilities in [0, 1])."""

    scene_seed: int = 0
    #: the scene sampler's occlusion mix (envs.scene.sampler.MIXES); None: the world's own mix with a
    #: `world` (else "default"), as eval.episodes.env_config(None, world) makes it
    mix: str | None = None
    #: the living orchard's fields (issue 16): a preset of envs.config.PRESETS ("living") or a YAML file of
    #: PickConfig fields; None: v0's still life. The twin's cladodes then sway as DragonFruitPick-v1's do
    #: for the same seed (gusts on the control grid from the first segment, the episode's start) and its
    #: camera reports each period (Emulator.reports). Its mix is used unless `mix` names one ("default" too).
    world: str | None = None
    vision: str = "env"  # "env": the environment's detection at reset; "perfect": the true cut pose
    #: whose camera the twin reports: "v0" (first-order IK) or "v1" (DragonFruitPick-v1's exact IK)
    env_version: str = "v0"
    time_scale: float = 1.0  # simulated seconds per wall-clock second
    #: heartbeat periods without a valid frame before the watchdog stops the arm (protocol: 3);
    #: more only for tests whose subject is not the watchdog, on a loaded machine
    watchdog_misses: int = p.WATCHDOG_MISSES
    corrupt: float = 0.0  # per byte, both directions
    drop: float = 0.0  # per frame, both directions
    latency: float = 0.0  # s added to every frame, each direction
    line_rate: bool = True  # pace bytes at the port's baud rate
    baud: int | None = None  # None: the baud the host set on the port (termios)
    max_tx_backlog: float = 0.05  # s of line time queued before telemetry is skipped
    rx_buffer: int = 4096  # bytes the receive buffer holds; past that the oldest are dropped
    queue_size: int = 4
    estop_decel: float = 4.0  # ESTOP deceleration as a multiple of a_max
    tracking_limit: tuple[float, ...] = (0.3, 0.05, 0.3, 0.3, 0.3, 0.3)  # rad (J2: m)
    limit_margin: tuple[float, ...] = (0.02, 0.005, 0.02, 0.02, 0.02, 0.02)  # rad (J2: m)
    over_torque_time: float = 0.1  # s at the torque limit before OVER_TORQUE
    fault_seed: int = 0
    #: HANDSHAKE_ACK's firmware build number
    firmware_build: int = FIRMWARE
    #: the MCU's brain: "python" (this package's state machine) or "c" (the firmware core,
    #: policies/deploy/firmware/core, built and loaded by c_core; the emulator keeps the pty and the arm)
    firmware: str = "python"
    #: physics step [s], a whole number of 1 ms ticks (None: the model's, 2 ms); 1 ms runs the Python
    #: MCU on every controller tick, as the firmware does (the differential test of the two)
    physics_dt: float | None = None

    def validate(self) -> "EmulatorConfig":
        """Check every option (ValueError naming the first bad one); returns self, so that it chains."""
        if not isinstance(self.scene_seed, int) or self.scene_seed < 0:
            raise ValueError(f"scene_seed = {self.scene_seed!r}: expected an integer >= 0")
        if self.mix is not None and self.mix not in MIXES:
            raise ValueError(f"mix = {self.mix!r}: expected None or one of {sorted(MIXES)}")
        if self.world is not None:
            self.pick_config()  # a bad preset, file or field is an error here
            if self.env_version != "v1":
                raise ValueError(
                    f"world = {self.world!r}: the living orchard is DragonFruitPick-v1's, set env_version='v1'"
                )
        if self.vision not in ("env", "perfect"):
            raise ValueError(f"vision = {self.vision!r}: expected 'env' or 'perfect'")
        if self.env_version not in ("v0", "v1"):
            raise ValueError(f"env_version = {self.env_version!r}: expected 'v0' or 'v1'")
        if not (math.isfinite(self.time_scale) and 0.01 <= self.time_scale <= 100):
            raise ValueError(f"time_scale = {self.time_scale!r}: expected a number in [0.01, 100]")
        for name in ("corrupt", "drop"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f"{name} = {v!r}: expected a probability in [0, 1]")
        if not (math.isfinite(self.latency) and 0.0 <= self.latency <= 10.0):
            raise ValueError(f"latency = {self.latency!r}: expected seconds in [0, 10]")
        if self.firmware not in ("python", "c"):
            raise ValueError(f"firmware = {self.firmware!r}: expected 'python' or 'c'")
        if self.firmware == "c" and not (self.rx_buffer <= 4096 and self.queue_size <= 16):
            raise ValueError(
                f"rx_buffer = {self.rx_buffer!r}, queue_size = {self.queue_size!r}: the firmware core holds at most "
                "4096 bytes (DP_RX_CAP) and 16 queued segments (DP_QUEUE_MAX)"
            )
        if not (isinstance(self.firmware_build, int) and 0 <= self.firmware_build <= 0xFFFFFFFF):
            raise ValueError(f"firmware_build = {self.firmware_build!r}: expected an integer in 0..2**32-1")
        if self.physics_dt is not None and not (
            isinstance(self.physics_dt, float) and 1 <= round(self.physics_dt / 1e-3) <= 10
            and abs(self.physics_dt / 1e-3 - round(self.physics_dt / 1e-3)) < 1e-9
        ):  # fmt: skip
            raise ValueError(f"physics_dt = {self.physics_dt!r}: expected None or 1..10 whole ms")
        if self.baud is not None and not (isinstance(self.baud, int) and self.baud > 0):
            raise ValueError(f"baud = {self.baud!r}: expected a positive integer or None")
        for name in ("estop_decel", "over_torque_time", "max_tx_backlog"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r}: expected a number > 0")
        if not (isinstance(self.queue_size, int) and 1 <= self.queue_size <= 255):
            raise ValueError(
                f"queue_size = {self.queue_size!r}: expected an integer in 1..255 (TELEMETRY's u8 queue_depth)"
            )
        if not (isinstance(self.rx_buffer, int) and self.rx_buffer >= 2 * p.MAX_ENCODED):
            raise ValueError(
                f"rx_buffer = {self.rx_buffer!r}: expected an integer >= {2 * p.MAX_ENCODED} (two longest frames)"
            )
        for name in ("tracking_limit", "limit_margin"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (N_JOINTS,) or not np.all(np.isfinite(v) & (v > 0)):
                raise ValueError(f"{name} = {getattr(self, name)!r}: expected {N_JOINTS} numbers > 0")
        return self

    def pick_config(self) -> PickConfig:
        """The twin's world as a PickConfig (envs.config.world_config, as eval's env makes it: `mix`
        on top where set; vision aside)."""
        if self.world is None:
            return world_config({}, self.mix)
        try:
            return world_config(world_fields(self.world), self.mix)
        except ValueError as e:
            raise ValueError(f"world = {self.world!r}: {e}") from None
