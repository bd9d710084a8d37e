"""Output folders of the exports: checked before anything is written."""

from __future__ import annotations

import shutil
from pathlib import Path

from fortezza.errors import UserError

MARK = ".fortezza-export"
"""A file that marks a folder as a Fortezza export: a re-export replaces it whole."""


def check_out_folder(out: Path) -> None:
    """`out` must be new, empty, or an earlier Fortezza export (which is replaced)."""
    out = Path(out)
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not (out / MARK).exists())):
        raise UserError(
            f"{out}: exists and is not a Fortezza export; choose an empty or new folder"
        )


def check_free_space(out: Path, need_bytes: int) -> None:
    """`UserError` when the disk under `out` has less than `need_bytes` (+10 %) free."""
    probe = Path(out)
    while not probe.exists():
        probe = probe.parent
    free = shutil.disk_usage(probe).free
    if free < 1.1 * need_bytes:
        raise UserError(
            f"{out}: about {need_bytes / 1e6:.0f} MB needed, {free / 1e6:.0f} MB free on that disk; "
            "free some space or write elsewhere (nothing was written)"
        )
