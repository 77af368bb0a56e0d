"""The HTML of the report (:mod:`analysis.report`): the page, its tables and notes.

Tables stay narrow and readable: a value and its 95% interval columns (``x``, ``x_lo``,
``x_hi``) are merged into one ``x [95%]`` text column (no interval where there is none,
e.g. one sample), ratios are shown in percent and named ``x (%)``, and at most
``max_rows`` rows are shown. Every table sits in its own horizontally scrolling box and
every figure has its definition beside it (:func:`figure`), so the page reads at 1,280 px
without a horizontal page scroll (docs/report.md). The CSS is inline, so the page
references nothing outside itself (the figures are embedded by
:mod:`analysis.report_figures`).
"""

from __future__ import annotations

import html
from pathlib import Path

import pandas as pd

__all__ = [
    "answer",
    "document",
    "figure",
    "is_percent",
    "metric_text",
    "note",
    "raw_table",
    "table",
]

_CSS = """
*{box-sizing:border-box}
body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222;
line-height:1.4}
h1{font-size:1.6em;overflow-wrap:anywhere}
h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
.scroll{max-width:100%;overflow-x:auto;margin:.6em 0}
table{border-collapse:collapse;font-size:.85em}
td,th{border:1px solid #ccc;padding:.25em .5em;text-align:right;vertical-align:top}
th{background:#f0f0f0}td:first-child,th:first-child{text-align:left}
code{background:#f4f4f4;padding:0 .2em;overflow-wrap:anywhere}
.note{color:#666;font-style:italic}
.answer{background:#f6f8fb;border-left:4px solid #4a78b5;padding:.4em .8em;margin:.8em 0}
figure{margin:1em 0}figcaption{color:#444;font-size:.9em;max-width:60em}
img{max-width:100%;height:auto;display:block;margin:.5em 0}
"""
#: Ratios shown in percent, in the report's tables and figures.
_PERCENT_PREFIXES = ("cost_vs_no_help", "regret", "improved_fraction", "worsened_fraction",
                     "success_rate", "detected_fraction", "fraction")  # fmt: skip


def is_percent(col: str) -> bool:
    """Whether metric ``col`` is a ratio, shown in percent."""
    return col.startswith(_PERCENT_PREFIXES)


def document(root: Path, parts: list[str]) -> str:
    """The HTML file: head with the inline CSS, then the non-empty parts in order."""
    body = "\n".join(p for p in parts if p)
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f"<title>desim report {html.escape(root.name)}</title><style>{_CSS}</style></head>"
        f"<body>\n{body}\n</body></html>\n"
    )


def table(df: pd.DataFrame, max_rows: int = 60) -> str:
    """HTML table; ratio columns are shown in percent and renamed ``name (%)``."""
    if not len(df):
        return '<p class="note">no rows</p>'
    shown = _with_intervals(df.head(max_rows))
    for c in shown.columns:
        if is_percent(str(c)) and pd.api.types.is_numeric_dtype(shown[c]):
            # 1e-6 % is far below the solvers' tolerance: show it as 0, not as 4e-11
            shown[c] = (shown[c] * 100.0).round(6)
            shown = shown.rename(columns={c: f"{c} (%)"})
    out = shown.to_html(index=False, border=0, na_rep="–", float_format=lambda x: f"{x:.4g}")
    out = f'<div class="scroll">{out}</div>'
    if len(df) > max_rows:
        out += f'<p class="note">{len(df) - max_rows} more rows not shown</p>'
    return out


def raw_table(header: list[str], rows: list[list[str]]) -> str:
    """A table of cells that are already HTML (callers escape), in its scrolling box."""
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f'<div class="scroll"><table><tr>{head}</tr>{body}</table></div>'


def figure(img: str, caption: str) -> str:
    """A figure (an ``<img>`` element) with its definition as caption (escaped); "" if
    there is no image."""
    if not img:
        return ""
    return f"<figure>{img}<figcaption>{html.escape(caption)}</figcaption></figure>"


def answer(text_html: str) -> str:
    """A highlighted one-paragraph answer to a headline question (already HTML)."""
    return f'<p class="answer">{text_html}</p>'


def _with_intervals(df: pd.DataFrame) -> pd.DataFrame:
    """Merge ``x``, ``x_lo``, ``x_hi`` (or ``x_mean`` with ``x_lo``/``x_hi``) into one text
    column ``x [95%]`` so that tables stay narrow."""
    out = df.copy()
    for c in list(df.columns):
        base = str(c).removesuffix("_mean")
        lo, hi = f"{base}_lo", f"{base}_hi"
        if lo not in df or hi not in df or c in (lo, hi):
            continue
        k = 100.0 if is_percent(str(c)) else 1.0
        text = [
            "–" if pd.isna(v) else f"{v * k:.4g}" + ("" if _no_interval(v, a, b)
                                                     else f" [{a * k:.3g}, {b * k:.3g}]")
            for v, a, b in zip(df[c], df[lo], df[hi], strict=True)
        ]  # fmt: skip
        name = f"{c} (%) [95%]" if k != 1.0 else f"{c} [95%]"
        out[c] = text
        out = out.drop(columns=[lo, hi]).rename(columns={c: name})
    return out


def _no_interval(v: float, lo: float, hi: float) -> bool:
    """An interval not worth printing: missing, or of zero width around the value (one
    sample: "351.4 [351.4, 351.4]" says nothing)."""
    return bool(pd.isna(lo) or pd.isna(hi) or (lo == hi == v))


def note(text: str) -> str:
    """A paragraph of explanatory text (escaped), set in grey italics."""
    return f'<p class="note">{html.escape(text)}</p>'


def metric_text(row: pd.Series, col: str, unit: str = "") -> str | None:
    """``value [lo, hi] unit`` of one metric, percent for ratios; None if absent."""
    if col not in row or pd.isna(row[col]):
        return None
    k = 100.0 if is_percent(col) else 1.0
    unit = "%" if is_percent(col) else unit
    base = col.removesuffix("_mean")
    lo, hi = row.get(f"{base}_lo"), row.get(f"{base}_hi")
    r = 6 if k != 1.0 else 300  # see table: 1e-6 % is solver noise

    def num(v: float) -> str:
        return f"{round(v * k, r) + 0.0:.4g}"

    text = num(row[col])
    if lo is not None and hi is not None and not _no_interval(row[col], lo, hi):
        text += f" [{num(lo)}, {num(hi)}]"
    return f"{text} {unit}".strip()
