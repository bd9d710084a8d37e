"""The choices of the step's options, as `Literal` types, importable without the
step's heavy modules (the CLI offers them while `fortezza --help` stays fast)."""

from typing import Literal

ReferenceMap = Literal["markers", "sfm"]
"""How the reference epoch is mapped: the marker-only bundle adjustment (as every
later epoch) or triangulated from the SfM poses of model/sparse."""
