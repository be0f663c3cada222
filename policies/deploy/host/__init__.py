"""The host side of the deployment: a policy drives the lower controller over the serial link.

targets (where the camera's report comes from), live (a live camera's report each control period),
config, gate, clock (the MCU's clock seen from the host), sent (which target the MCU runs), run (the
control loop: Adapter), telemetry_log (CSV log, events, replay plot). The rules of the wire are in
docs/protocol.md; this package imports nothing of the emulator.
"""

from policies.deploy.camera_report import TargetError
from policies.deploy.host.clock import McuClock
from policies.deploy.host.config import AdapterConfig
from policies.deploy.host.gate import Gate
from policies.deploy.host.live import LiveFileTarget, LiveTarget
from policies.deploy.host.run import Adapter, AdapterError, CameraRefused
from policies.deploy.host.sent import SentTargets
from policies.deploy.host.targets import DictTarget, FileTarget, PoseTarget, TargetInfo, TargetSource
from policies.deploy.host.telemetry_log import read_log, replay

__all__ = [
    "Adapter", "AdapterConfig", "AdapterError", "CameraRefused", "DictTarget", "FileTarget", "Gate",
    "LiveFileTarget", "LiveTarget", "McuClock", "PoseTarget", "SentTargets", "TargetError", "TargetInfo",
    "TargetSource", "read_log", "replay",
]  # fmt: skip
