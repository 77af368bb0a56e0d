"""docs/scenarios.md is generated from the models and kept equal to them."""

from __future__ import annotations

from pathlib import Path

from scenarios.docgen import MEANINGS, fields, render

DOC = Path(__file__).resolve().parents[2] / "docs" / "scenarios.md"


def test_the_scenario_guide_is_the_one_the_models_generate() -> None:
    assert DOC.read_text(encoding="utf-8") == render(), (
        "docs/scenarios.md is stale: python -m scenarios.docgen > docs/scenarios.md"
    )


def test_every_field_is_documented_and_every_note_names_a_field() -> None:
    text = render()
    keys = fields()
    assert "timing.duration" in keys and "faults[].kind" in keys and "network.burst" in keys
    for key in keys:
        assert f"| `{key}` |" in text, key
    assert not [k for k in MEANINGS if k not in keys]  # no note outlives its field
