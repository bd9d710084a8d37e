"""The choices of the generator's options, as `Literal` types, importable without
NumPy and the renderer (the CLI offers them while `fortezza --help` stays fast)."""

from typing import Literal

Preset = Literal["quick", "full", "large"]
"""quick: reduced resolution, 3 epochs (tests, demo); full: the study's photos, 12 epochs;
large: a 100 m curtain wall with three bastions, a ~400-photo drone survey at low
resolution (scaling of the reconstruction, not texture)."""
