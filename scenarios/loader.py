"""Scenario loading: built-in names or TOML files, ``--set`` overrides, one-line errors.

A scenario is a TOML document validated into :class:`desim.scenario.Scenario`.  Any
problem (unknown key, wrong type, a string for a number, negative period, a vehicle
outside the region or inside an obstacle, an id past the fleet, a run beyond the work
bounds, a random placement that cannot fit, a malformed override) raises
:class:`ScenarioError`, whose message is one line naming the source, the field and the
offending value; the CLI prints it and exits with status 2 before anything is
simulated or written.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import ValidationError

from desim.scenario import Scenario
from scenarios import toml
from scenarios.toml import parse_value

__all__ = ["ScenarioError", "apply_overrides", "builtin_names", "load", "load_dict", "parse_value"]


class ScenarioError(ValueError):
    """Bad scenario input; ``str(err)`` is a single line naming field and value."""


def builtin_names() -> list[str]:
    """Names of the built-in scenarios (files of `scenarios/builtin`)."""
    return toml.builtin_names("builtin")


def read_source(name_or_path: str | Path) -> tuple[dict[str, Any], str]:
    """The raw TOML table of a built-in name or a file path, and a label for errors."""
    data, label, _ = toml.read_toml(name_or_path, "builtin", "scenario", ScenarioError)
    return data, label


def apply_overrides(data: dict[str, Any], overrides: list[str], label: str) -> dict[str, Any]:
    """``data`` with ``dotted.key=value`` overrides applied (list items by index:
    ``faults.0.start=2``); ``data`` itself is not changed."""
    for item in overrides:
        if "=" not in item:
            raise ScenarioError(f"{label}: --set {item!r}: expected key.path=value")
        key, _, raw = item.partition("=")
        key = key.strip()
        try:
            data = toml.set_path(data, toml.split_key(key), parse_value(raw.strip()), key)
        except ValueError as exc:
            raise ScenarioError(f"{label}: --set {exc}") from None
    return data


def load_dict(data: dict[str, Any], label: str = "scenario") -> Scenario:
    """Validate a scenario table into a :class:`Scenario` (ScenarioError on bad input)."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(toml.one_line(exc, label, "scenario")) from None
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
    data = apply_overrides(data, list(overrides or []), label)
    if seed is not None:
        data["seed"] = seed
    return load_dict(data, label)
