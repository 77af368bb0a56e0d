"""The diagrams are drawn from the tables, and docs/protocol.md shows the current ones."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from protocol.diagram import docs_block, properties_block, render, update_docs
from protocol.fsm import IGNORE, VARIANTS

DOCS = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"


def test_docs_show_the_diagrams_of_the_current_tables():
    text = DOCS.read_text()
    for name in VARIANTS:
        assert docs_block(name) in text, f"docs/protocol.md is stale for {name}: regenerate it"
    assert properties_block() in text, "docs/protocol.md's property table is stale"
    assert update_docs(text) == text


@pytest.mark.parametrize("name", list(VARIANTS))
@pytest.mark.parametrize("fmt", ["mermaid", "dot"])
def test_every_row_is_drawn_or_listed(name, fmt):
    text = render(name, fmt)
    assert text == render(VARIANTS[name], fmt)  # deterministic, by name or object
    arrow = " -->|" if fmt == "mermaid" else " -> "
    edges = [ln for ln in text.splitlines() if arrow in ln]
    ignored = [ln for ln in text.splitlines() if "ignored in" in ln]
    rows = [r for rows in VARIANTS[name].table.values() for r in rows]
    assert len(edges) == sum(r.target != IGNORE for r in rows)
    assert len(ignored) == sum(r.target == IGNORE for r in rows)
    # two subgraphs: requester (Fig. 2(a)) and helper (Fig. 2(b))
    assert text.count("Figure 2(a)") == 1 and text.count("Figure 2(b)") == 1


def test_labels_read_trigger_guard_actions():
    text = render("paper")
    assert 'WaitingOffer -->|"Offer [offer_better] / cancel_offer"| AcceptingOffer' in text
    assert 'WaitingOffer -->|"Offer [else] / cancel_offer"| RejectingOffer' in text
    assert 'Waiting -->|"timeout:rerequest"| SendingRequest' in text
    assert re.search(r'MovingToWaypoint\["MovingToWaypoint \(waypoint timer\)"\]', text)
    assert 'SendingOffer(["SendingOffer"])' in text  # transient: rounded
    dot = render("hardened", "dot")
    assert dot.startswith('digraph "hardened" {') and "subgraph cluster_helper" in dot


def test_bad_arguments():
    with pytest.raises(ValueError, match="fmt"):
        render("paper", "svg")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="variant"):
        render("seed")
    with pytest.raises(ValueError, match="markers"):
        update_docs("no markers here")
