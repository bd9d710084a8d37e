"""The viewer's modes, as a `Literal` type, importable without viser (the CLI offers
them while `fortezza --help` stays fast)."""

from typing import Literal, get_args

Mode = Literal["public", "engineer", "pilot"]
"""public: plain language and the guided tour; engineer: pairs, epochs and tools;
pilot: the areas beyond their limits and the drone viewpoints."""
MODES: tuple[Mode, ...] = get_args(Mode)
