"""Draw the help protocol's state diagram (seed Figure 2) from the transition tables.

The diagram is generated, never drawn by hand: :func:`render` walks the table of a
variant and emits one edge per row (``trigger [guards] / effects``), the
requester and helper roles as two subgraphs (Figure 2(a) and 2(b)), transient
states as rounded nodes, waiting states with their timer, ``STAY`` rows as
self-loops and ``IGNORE`` rows as comments.  ``docs/protocol.md`` holds the
mermaid rendering of every variant between markers; :func:`update_docs` rewrites
those blocks and a test fails when the docs lag behind the tables.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Literal

from protocol.fsm import HELPER, IGNORE, REQUESTER, STAY, VARIANTS, Row, Variant

__all__ = ["docs_block", "properties_block", "render", "update_docs"]

_TITLES = {REQUESTER: "Requester j (Figure 2(a))", HELPER: "Helper i (Figure 2(b))"}


def _variant(variant: str | Variant) -> Variant:
    if isinstance(variant, Variant):
        return variant
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {sorted(VARIANTS)}, got {variant!r}")
    return VARIANTS[variant]


def _states(var: Variant, role: str) -> list[str]:
    """States of ``role`` in first-appearance order of the table (deterministic)."""
    seen: dict[str, None] = {}
    for (state, _), rows in var.table.items():
        for s in (state, *(r.target for r in rows)):
            if var.roles.get(s) == role:
                seen.setdefault(s, None)
    return list(seen)


def _label(kind: str, row: Row, rows: tuple[Row, ...]) -> str:
    text = kind
    if row.guards:
        text += " [" + " & ".join(row.guards) + "]"
    elif len(rows) > 1:
        text += " [else]"
    if row.effects:
        text += " / " + ", ".join(row.effects)
    return text


def _edges(var: Variant) -> list[tuple[str, str, str]]:
    out = []
    for (state, kind), rows in var.table.items():
        for row in rows:
            if row.target == IGNORE:
                continue
            target = state if row.target == STAY else row.target
            out.append((state, target, _label(kind, row, rows)))
    return out


def _ignored(var: Variant) -> list[tuple[str, str, str]]:
    out = []
    for (state, kind), rows in var.table.items():
        for row in rows:
            if row.target == IGNORE:
                guard = f" [{' & '.join(row.guards)}]" if row.guards else ""
                out.append((state, kind + guard, row.why))
    return out


def _node_text(var: Variant, state: str) -> str:
    timer = var.waiting.get(state)
    return f"{state} ({timer} timer)" if timer else state


def render(variant: str | Variant, fmt: Literal["mermaid", "dot"] = "mermaid") -> str:
    """The state diagram of ``variant`` as mermaid or graphviz dot source.

    Parameters
    ----------
    variant
        ``"paper"``, ``"hardened"``, ``"robust"`` or a :class:`~protocol.fsm.Variant`.
    fmt
        ``"mermaid"`` (a ``flowchart``) or ``"dot"``.

    Returns
    -------
    str
        Diagram source ending with a newline; the same table gives the same text.
    """
    var = _variant(variant)
    if fmt == "mermaid":
        return _mermaid(var)
    if fmt == "dot":
        return _dot(var)
    raise ValueError(f"fmt must be 'mermaid' or 'dot', got {fmt!r}")


def _mermaid(var: Variant) -> str:
    lines = ["flowchart TB"]
    for role in (REQUESTER, HELPER):
        lines.append(f'  subgraph {role}["{_TITLES[role]}"]')
        for s in _states(var, role):
            text = _node_text(var, s)
            shape = f'(["{text}"])' if s in var.transient else f'["{text}"]'
            lines.append(f"    {s}{shape}")
        lines.append("  end")
    for a, b, label in _edges(var):
        lines.append(f'  {a} -->|"{label}"| {b}')
    for state, kind, why in _ignored(var):
        lines.append(f"%% ignored in {state}: {kind} ({why})")
    return "\n".join(lines) + "\n"


def _dot(var: Variant) -> str:
    lines = [f'digraph "{var.name}" {{', "  rankdir=TB;", "  node [shape=box];"]
    for role in (REQUESTER, HELPER):
        lines.append(f"  subgraph cluster_{role} {{")
        lines.append(f'    label="{_TITLES[role]}";')
        for s in _states(var, role):
            style = ', style="rounded,dashed"' if s in var.transient else ""
            lines.append(f'    {s} [label="{_node_text(var, s)}"{style}];')
        lines.append("  }")
    for a, b, label in _edges(var):
        lines.append(f'  {a} -> {b} [label="{label}"];')
    for state, kind, why in _ignored(var):
        lines.append(f"  // ignored in {state}: {kind} ({why})")
    lines.append("}")
    return "\n".join(lines) + "\n"


def _markers(name: str) -> tuple[str, str]:
    return f"<!-- BEGIN protocol-diagram {name} -->", f"<!-- END protocol-diagram {name} -->"


def docs_block(variant: str) -> str:
    """The fenced mermaid block of ``variant`` as it appears in ``docs/protocol.md``."""
    begin, end = _markers(variant)
    return f"{begin}\n```mermaid\n{render(variant, 'mermaid')}```\n{end}"


_PROPS_BEGIN, _PROPS_END = "<!-- BEGIN protocol-properties -->", "<!-- END protocol-properties -->"


def properties_block() -> str:
    """The property registry (:mod:`protocol.properties`) as the table in the docs."""
    from protocol.properties import PROPERTIES

    lines = [_PROPS_BEGIN, "| property | kind | checked by | definition |", "|---|---|---|---|"]
    for p in PROPERTIES.values():
        who = " and ".join(w for w, on in (("monitor", p.monitor), ("checker", p.checker)) if on)
        note = " (variants that use episodes)" if p.episodes_only else ""
        lines.append(f"| `{p.name}` | {p.kind} | {who} | {p.summary}{note} |")
    return "\n".join([*lines, _PROPS_END])


def _constant(block: str) -> Callable[[re.Match[str]], str]:
    """A ``re.sub`` replacement that inserts ``block`` verbatim (no escapes read)."""
    return lambda _m: block


def update_docs(text: str) -> str:
    """``text`` with every ``protocol-diagram`` block and the property table regenerated.

    Raises
    ------
    ValueError
        A variant's markers (or the property table's) are missing from ``text``.
    """
    pattern = re.compile(re.escape(_PROPS_BEGIN) + r".*?" + re.escape(_PROPS_END), re.DOTALL)
    if not pattern.search(text):
        raise ValueError(f"docs text lacks the markers {_PROPS_BEGIN!r} ... {_PROPS_END!r}")
    text = pattern.sub(lambda _m: properties_block(), text)
    for name in VARIANTS:
        begin, end = _markers(name)
        pattern = re.compile(re.escape(begin) + r".*?" + re.escape(end), re.DOTALL)
        if not pattern.search(text):
            raise ValueError(f"docs text lacks the markers {begin!r} ... {end!r}")
        text = pattern.sub(_constant(docs_block(name)), text)
    return text
