"""TOML shared by scenarios and sweep specs: reading, dotted keys, one-line errors, writing.

A scenario (`scenarios/builtin/*.toml`) and a sweep spec (`scenarios/builtin/sweeps/`)
are both TOML tables named by a built-in name or a path; both take ``dotted.key=value``
settings (``--set`` on the command line, a sweep's ``set`` and its factors), list items
by index (``faults.0.start``); and both report a bad field in one line naming the field
and the value (docs/reading.md 5b).  This module is that code, once, and :func:`dumps`,
which writes a model dump back as TOML (``desim scenarios --show``, ``desim shrink``).
"""

from __future__ import annotations

import copy
import json
import math
import re
import tomllib
from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import ValidationError

__all__ = [
    "builtin_names",
    "dumps",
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


# --------------------------------------------------------------------------- writing

_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def dumps(table: Mapping[str, Any], *, unset: bool = False) -> str:
    """``table`` (a JSON-like model dump) as a TOML document that ``tomllib`` reads back
    equal.

    Tables become ``[a.b]`` sections, lists of tables ``[[a]]`` sections, other values
    inline (strings as basic strings, floats in ``repr`` form, so every float reads back
    bit for bit). TOML has no null: a ``None`` value is left out, so a model reading the
    document back gives that field its default; ``unset=True`` writes it as a comment
    (``# key: unset``) so a reader sees every field. ValueError names a value TOML cannot
    hold (``None`` inside a list, a type other than dict, list, str, int, float, bool).
    """
    lines: list[str] = []
    _write_table(lines, [], table, unset)
    return "\n".join(lines).lstrip("\n") + "\n"


def _is_table_array(value: Any) -> bool:
    return (
        isinstance(value, list | tuple)
        and bool(value)
        and all(isinstance(v, Mapping) for v in value)
    )


def _write_table(lines: list[str], path: list[str], table: Mapping[str, Any], unset: bool) -> None:
    nested = []
    for key, value in table.items():
        if value is None:
            if unset:
                lines.append(f"# {_key(key)}: unset")
        elif isinstance(value, Mapping) or _is_table_array(value):
            nested.append((key, value))  # after every plain key: a header closes the table
        else:
            lines.append(f"{_key(key)} = {_value(value, [*path, key])}")
    for key, value in nested:
        header = ".".join(_key(k) for k in [*path, key])
        for item in [value] if isinstance(value, Mapping) else value:
            lines += ["", f"[[{header}]]" if not isinstance(value, Mapping) else f"[{header}]"]
            _write_table(lines, [*path, key], item, unset)


def _key(key: Any) -> str:
    key = str(key)
    return key if _BARE_KEY.match(key) else _string(key)


def _string(text: str) -> str:
    # JSON's escapes are TOML's (\" \\ \n \t \uXXXX); TOML also wants DEL escaped.
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _value(value: Any, path: list[str]) -> str:
    where = ".".join(str(p) for p in path)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return repr(value) if math.isfinite(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, str):
        return _string(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_value(v, [*path, str(i)]) for i, v in enumerate(value)) + "]"
    if isinstance(value, Mapping):
        items = [f"{_key(k)} = {_value(v, [*path, k])}" for k, v in value.items() if v is not None]
        return "{ " + ", ".join(items) + " }" if items else "{}"
    if value is None:
        raise ValueError(f"{where}: TOML has no null (inside a list)")
    raise ValueError(f"{where}: cannot write {type(value).__name__} {value!r} as TOML")
