"""analysis.report_html: narrow tables with intervals and percent, escaped text, the page."""

from __future__ import annotations

import math
from pathlib import Path

import pandas as pd

from analysis.report_html import document, is_percent, metric_text, note, table


def test_intervals_merge_into_one_column_and_ratios_show_in_percent() -> None:
    df = pd.DataFrame(
        {
            "group": ["a", "b"],
            "latency_median": [2.0, math.nan],
            "latency_median_lo": [1.5, math.nan],
            "latency_median_hi": [3.0, math.nan],
            "regret_mean": [0.0123, 1e-13],
            "regret_lo": [0.01, math.nan],
            "regret_hi": [0.02, math.nan],
            "success_rate": [0.5, 4e-13],
        }
    )
    html = table(df)
    assert "latency_median [95%]" in html and "latency_median_lo" not in html
    assert "<td>2 [1.5, 3]</td>" in html and "<td>–</td>" in html
    assert "regret_mean (%) [95%]" in html and "<td>1.23 [1, 2]</td>" in html
    assert "success_rate (%)" in html and "<td>50</td>" in html
    assert "<td>0</td>" in html  # 4e-11 % is solver noise: shown as 0
    assert table(df.iloc[:0]) == '<p class="note">no rows</p>'
    assert "1 more rows not shown" in table(df, max_rows=1)


def test_metric_text() -> None:
    row = pd.Series({"regret_mean": 0.05, "regret_lo": 0.01, "regret_hi": 0.1, "t": 2.5,
                     "gap": math.nan})  # fmt: skip
    assert metric_text(row, "regret_mean") == "5 [1, 10] %"
    assert metric_text(row, "t", "s") == "2.5 s"
    assert metric_text(row, "gap") is None and metric_text(row, "absent") is None
    assert is_percent("detected_fraction") and not is_percent("latency_median")


def test_text_is_escaped_and_the_page_keeps_its_non_empty_parts() -> None:
    assert note("a < b & c") == '<p class="note">a &lt; b &amp; c</p>'
    page = document(Path("/data/<sweep>"), ["<h2>A</h2>", "", "<p>b</p>"])
    assert page.startswith("<!DOCTYPE html>") and page.endswith("</body></html>\n")
    assert "<title>desim report &lt;sweep&gt;</title>" in page
    assert "<h2>A</h2>\n<p>b</p>" in page
    assert "http" not in page and "<link" not in page
