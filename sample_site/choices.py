"""The choices of the generator's options, as `Literal` types, importable without
NumPy and the renderer (the CLI offers them while `fortezza --help` stays fast)."""

from typing import Literal

Preset = Literal["quick", "full"]
"""quick: reduced resolution, 3 epochs (tests, demo); full: the study's photos, 12 epochs."""
