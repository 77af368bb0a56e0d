"""Scenario loading: built-in names or TOML files, ``--set`` overrides, one-line errors.

A scenario is a TOML document validated into :class:`desim.config.Scenario`.  Any
problem (unknown key, wrong type, negative period, a vehicle outside the region or
inside an obstacle, a malformed override) raises :class:`ScenarioError`, whose message
is one line naming the source, the field and the offending value; the CLI prints it and
exits with status 2 before anything is written.
"""

from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from desim.config import Scenario

__all__ = ["ScenarioError", "apply_overrides", "builtin_names", "load", "load_dict", "parse_value"]


class ScenarioError(ValueError):
    """Bad scenario input; ``str(err)`` is a single line naming field and value."""


def builtin_names() -> list[str]:
    """Names of the built-in scenarios (files of `scenarios/builtin`)."""
    root = resources.files("scenarios") / "builtin"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def _builtin_text(name: str) -> str:
    return (resources.files("scenarios") / "builtin" / f"{name}.toml").read_text()


def read_source(name_or_path: str | Path) -> tuple[dict[str, Any], str]:
    """The raw TOML table of a built-in name or a file path, and a label for errors."""
    text_name = str(name_or_path)
    if text_name in builtin_names():
        text, label = _builtin_text(text_name), text_name
    else:
        path = Path(name_or_path)
        if not path.is_file():
            raise ScenarioError(
                f"scenario {text_name!r}: not a built-in name ({', '.join(builtin_names())}) "
                "nor an existing file"
            )
        text, label = path.read_text(), str(path)
    try:
        return tomllib.loads(text), label
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{label}: invalid TOML: {exc}") from None


def parse_value(text: str) -> Any:
    """A ``--set`` value: any TOML value (``0.1``, ``true``, ``[1, 2]``), else a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(data: dict[str, Any], overrides: list[str], label: str) -> dict[str, Any]:
    """Apply ``dotted.key=value`` overrides (list items by index: ``faults.0.start=2``)."""
    for item in overrides:
        if "=" not in item:
            raise ScenarioError(f"{label}: --set {item!r}: expected key.path=value")
        key, _, raw = item.partition("=")
        parts = key.strip().split(".")
        if not all(parts):
            raise ScenarioError(f"{label}: --set {item!r}: empty key component")
        node: Any = data
        for depth, part in enumerate(parts[:-1]):
            where = ".".join(parts[: depth + 1])
            if isinstance(node, list):
                if not part.isdigit() or int(part) >= len(node):
                    raise ScenarioError(f"{label}: --set {key}: no list item {where}")
                node = node[int(part)]
            elif isinstance(node, dict):
                node = node.setdefault(part, {})
            else:
                raise ScenarioError(f"{label}: --set {key}: {where} is not a table")
        last = parts[-1]
        value = parse_value(raw.strip())
        if isinstance(node, list):
            if not last.isdigit() or int(last) >= len(node):
                raise ScenarioError(f"{label}: --set {key}: no list item {last}")
            node[int(last)] = value
        elif isinstance(node, dict):
            node[last] = value
        else:
            raise ScenarioError(f"{label}: --set {key}: parent is not a table")
    return data


def _one_line(exc: ValidationError, label: str, data: dict[str, Any]) -> str:
    err = exc.errors()[0]
    loc = ".".join(str(p) for p in err["loc"]) or "scenario"
    msg = err["msg"].removeprefix("Value error, ")
    value = err.get("input")
    shown = "" if isinstance(value, dict) else f" (got {value!r})"
    more = f" [+{len(exc.errors()) - 1} more]" if len(exc.errors()) > 1 else ""
    return f"{label}: {loc}: {msg}{shown}{more}".replace("\n", " ")


def load_dict(data: dict[str, Any], label: str = "scenario") -> Scenario:
    """Validate a scenario table into a :class:`Scenario` (ScenarioError on bad input)."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(_one_line(exc, label, data)) from None
    except ValueError as exc:  # raised by validators outside pydantic's wrapping
        raise ScenarioError(f"{label}: {exc}".replace("\n", " ")) from None


def load(
    name_or_path: str | Path, overrides: list[str] | None = None, seed: int | None = None
) -> Scenario:
    """Load a built-in scenario by name or a TOML file, with ``--set`` overrides.

    >>> load("paper-fig1").fleet.size
    3
    """
    data, label = read_source(name_or_path)
    apply_overrides(data, list(overrides or []), label)
    if seed is not None:
        data["seed"] = seed
    return load_dict(data, label)
