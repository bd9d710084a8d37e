"""The choices of the step's options, as `Literal` types.

Kept apart from `sfm.py` (pycolmap, seconds to import) so that the CLI can offer
them as choices while `fortezza --help` stays fast.
"""

from typing import Literal

Matching = Literal["auto", "exhaustive", "sequential", "spatial", "vocabtree"]
"""Which image pairs are matched (`SfmConfig.matching`)."""
Mapper = Literal["incremental", "global"]
"""pycolmap's incremental mapper or the global one (GLOMAP) (`SfmConfig.mapper`)."""
