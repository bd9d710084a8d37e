"""The choices of the step's options, as `Literal` types, importable without the
step's heavy modules (the CLI offers them while `fortezza --help` stays fast)."""

from typing import Literal

Firmware = Literal["px4", "ardupilot", "generic"]
"""The autopilot the QGroundControl plan is written for (its firmwareType)."""
