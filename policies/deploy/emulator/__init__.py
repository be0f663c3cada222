"""An STM32F407 lower-controller emulator on a real pty, speaking docs/protocol.md.

config (options and firmware constants), wire (faults, line pacing, the fixed receive buffer),
checks (the firmware's frame, CONFIG and segment checks), mcu (the MCU state machine driving the
simulated arm), report (what it ran), `python -m policies.deploy.emulator` (the CLI). It imports
nothing of the host side: both meet in policies.deploy.protocol and the camera report's format.
"""

from policies.deploy.emulator.checks import limit_violation
from policies.deploy.emulator.config import EmulatorConfig
from policies.deploy.emulator.mcu import Emulator
from policies.deploy.emulator.report import AppliedSegment

__all__ = ["AppliedSegment", "Emulator", "EmulatorConfig", "limit_violation"]
