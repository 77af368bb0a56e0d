"""TOML input shared by scenarios and sweep specs: reading, dotted keys, one-line errors.

A scenario (`scenarios/builtin/*.toml`) and a sweep spec (`scenarios/builtin/sweeps/`)
are both TOML tables named by a built-in name or a path; both take ``dotted.key=value``
settings (``--set`` on the command line, a sweep's ``set`` and its factors), list items
by index (``faults.0.start``); and both report a bad field in one line naming the field
and the value (docs/reading.md 5b).  This module is that code, once.
"""

from __future__ import annotations

import copy
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import ValidationError

__all__ = [
    "builtin_names",
    "one_line",
    "parse_value",
    "read_toml",
    "set_path",
    "split_key",
]


def builtin_names(folder: str) -> list[str]:
    """Names of the ``*.toml`` files in ``scenarios/<folder>`` (empty if it is missing)."""
    root = resources.files("scenarios").joinpath(*folder.split("/"))
    if not root.is_dir():
        return []
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def read_toml(
    name_or_path: str | Path, folder: str, what: str, error: type[ValueError]
) -> tuple[dict[str, Any], str, Path | None]:
    """The table of built-in ``name_or_path`` (in ``scenarios/<folder>``) or of a file.

    Returns the table, a label for error messages (the name or the path) and the file's
    directory (``None`` for a built-in).  Raises ``error`` with one line: not a built-in
    and no such file, or invalid TOML.
    """
    text_name = str(name_or_path)
    names = builtin_names(folder)
    if text_name in names:
        res = resources.files("scenarios").joinpath(*folder.split("/"), f"{text_name}.toml")
        text, label, where = res.read_text(), text_name, None
    else:
        path = Path(name_or_path)
        if not path.is_file():
            known = ", ".join(names) or "none"
            raise error(f"{what} {text_name!r}: not a built-in name ({known}) nor an existing file")
        text, label, where = path.read_text(), str(path), path.parent
    try:
        return tomllib.loads(text), label, where
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{label}: invalid TOML: {exc}") from None


def parse_value(text: str) -> Any:
    """A ``--set`` value: any TOML value (``0.1``, ``true``, ``[1, 2]``), else a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def split_key(key: str) -> list[str]:
    """``"a.b.0"`` -> ``["a", "b", "0"]``; ValueError on an empty component."""
    parts = key.strip().split(".")
    if not all(parts):
        raise ValueError(f"empty component in {key!r}")
    return parts


def set_path(node: Any, parts: list[str], value: Any, dotted: str, depth: int = 0) -> Any:
    """A copy of ``node`` with ``parts`` set to ``value``; only the path is copied.

    Missing tables along the path are created; list items are addressed by index and
    must exist.  A sweep's base table is shared by every run, so copying only the
    containers along the path (not a deep copy per run) keeps planning 10^4 runs fast.
    ValueError names the key and where it fails.
    """
    if depth == len(parts):
        return copy.deepcopy(value)
    part, where = parts[depth], ".".join(parts[: depth + 1])
    if isinstance(node, list):
        if not part.isdigit() or int(part) >= len(node):
            raise ValueError(f"{dotted}: no list item {where}")
        out = list(node)
        out[int(part)] = set_path(node[int(part)], parts, value, dotted, depth + 1)
        return out
    if isinstance(node, dict):
        child = node.get(part, {}) if depth + 1 < len(parts) else None
        return {**node, part: set_path(child, parts, value, dotted, depth + 1)}
    raise ValueError(f"{dotted}: {'.'.join(parts[:depth])} is not a table")


def one_line(exc: ValidationError, label: str, root: str) -> str:
    """The first validation error as ``label: field.path: message (got value) [+n more]``."""
    err = exc.errors()[0]
    loc = ".".join(str(p) for p in err["loc"]) or root
    msg = err["msg"].removeprefix("Value error, ")
    value = err.get("input")
    shown = "" if isinstance(value, dict) else f" (got {value!r})"
    more = f" [+{len(exc.errors()) - 1} more]" if len(exc.errors()) > 1 else ""
    return f"{label}: {loc}: {msg}{shown}{more}".replace("\n", " ")
