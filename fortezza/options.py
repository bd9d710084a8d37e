"""CLI options over a step's config: an option left at None keeps the config's value."""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

C = TypeVar("C", bound="DataclassInstance")


def override(config: C, **values: Any) -> C:
    """`config` with the fields given a value other than None replaced.

    The CLI's options default to None so that the defaults live once, in the
    config dataclass: ``override(cfg.dense, max_size_px=dense_size)``.
    """
    given = {k: v for k, v in values.items() if v is not None}
    return dataclasses.replace(config, **given) if given else config
