"""Reading a versioned site-folder file: the one place a JSON file of the site is parsed.

Each file a step writes (`markers/<epoch>.json`, `cracks/<epoch>/<stem>.json`, ...)
carries `format_version`, an integer bumped whenever its content changes meaning.
The step's `io.py` owns the file: it writes it with `atomic_write_json` and reads it
back with `read_versioned_json`, which refuses, with a message that says what to
do, a file that is not JSON, has no version (written before versions existed) or
has another version than the one this Fortezza reads.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from fortezza.errors import UserError

FORMAT_KEY = "format_version"


class FormatError(UserError):
    """A site-folder file that cannot be read as the format this Fortezza knows."""


def read_json_object(path: Path, *, what: str) -> dict[str, Any]:
    """The JSON object in `path` (`what`: e.g. "marker map of one epoch").

    Raises:
        FileNotFoundError: no such file (callers decide whether that is an error).
        FormatError: unreadable, not UTF-8, not JSON, or not a JSON object.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise
    except UnicodeDecodeError:
        raise FormatError(f"{path}: not a UTF-8 text file") from None
    except OSError as e:
        raise FormatError(f"{path}: cannot read ({e.strerror or e})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as e:
        raise FormatError(f"{path}: not valid JSON (line {e.lineno}): {e.msg}") from None
    if not isinstance(data, dict):
        raise FormatError(f"{path}: expected a JSON object ({what})")
    return data


def check_version(path: Path, data: dict[str, Any], *, version: int, remedy: str) -> None:
    """Refuse a file whose `format_version` is not `version`.

    remedy: the command that rewrites the file (e.g. "fortezza markers SITE --force").
    """
    v = data.get(FORMAT_KEY)
    if v is None:
        raise FormatError(
            f"{path}: no {FORMAT_KEY} (written by an older Fortezza; this one reads "
            f"format {version}): run `{remedy}` to rewrite it"
        )
    if not isinstance(v, int) or isinstance(v, bool):
        raise FormatError(f"{path}: {FORMAT_KEY} {v!r} is not an integer")
    if v > version:
        raise FormatError(
            f"{path}: {FORMAT_KEY} {v} is newer than this Fortezza reads ({version}): "
            f"update Fortezza, or run `{remedy}` to rewrite it"
        )
    if v < version:
        raise FormatError(
            f"{path}: {FORMAT_KEY} {v} is older than this Fortezza reads ({version}): "
            f"run `{remedy}` to rewrite it"
        )


def read_versioned_json(path: Path, *, version: int, what: str, remedy: str) -> dict[str, Any]:
    """`read_json_object` + `check_version`: the JSON object of a versioned file."""
    data = read_json_object(path, what=what)
    check_version(path, data, version=version, remedy=remedy)
    return data
