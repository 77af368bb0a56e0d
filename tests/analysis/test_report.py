"""analysis.report.write_report: self-contained, every section, graceful with old data."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from analysis.report import write_report
from tests.resealing import reseal

_PROTOCOL_PREFIXES = (
    "episodes_",
    "violations_",
    "helpers_",
    "max_helpers",
    "time_to_",
    "messages_per",
)
SECTIONS = (
    "Summary",
    "At a glance",
    "Does help pay?",
    "Are faults detected",
    "Which properties were violated",
    "Effect of each factor",
    "Fault detection",
    "Coverage cost",
    "Help protocol",
    "Network: messages by fate",
    "Violations per property",
    "Worst runs",
    "Errors and violations",
)


def _assert_self_contained(text: str) -> None:
    assert "http://" not in text and "https://" not in text
    assert "<link" not in text and "<script" not in text and "@import" not in text
    assert "url(" not in text
    srcs = re.findall(r"""src\s*=\s*["']?([^"' >]*)""", text)
    assert srcs, "expected embedded figures"
    assert all(s.startswith("data:image/png;base64,") for s in srcs), srcs[:3]


def test_report_on_a_small_sweep(small_dataset: Path, tmp_path: Path) -> None:
    out = write_report(small_dataset, tmp_path / "sub" / "report.html")
    assert out == tmp_path / "sub" / "report.html" and out.is_file()
    text = out.read_text(encoding="utf-8")
    _assert_self_contained(text)
    for title in SECTIONS:
        assert title in text, title
    assert "sensing.noise_sigma" in text  # the swept parameter is named and plotted
    assert text.count("<img") >= 1  # the outcomes against the parameter
    assert "nan" not in re.sub(r'src="[^"]*"', "", text)  # no raw NaN anywhere
    # The headline numbers reconcile: injected = detected + missed + not judged.
    m = re.search(r"Of (\d+) injected blockages, <b>(\d+) were detected</b>.*?"
                  r"<b>(\d+) missed</b>; (\d+) not judged", text)  # fmt: skip
    assert m is not None
    inj, det, missed, unjudged = map(int, m.groups())
    assert inj == det + missed + unjudged
    for rid in range(4):
        assert f"desim replay {small_dataset} {rid}" in text
    assert "4 runs (ok: 4)" in text
    # Sections follow the columns the engine wrote (skipped with a note when absent).
    cols = pq.read_schema(next((small_dataset / "runs").glob("*.parquet"))).names
    assert ("no protocol columns" in text) == ("episodes_started" not in cols)
    assert ("episodes_started" in text) == ("episodes_started" in cols)
    has_violations = any(c.startswith("violations_") for c in cols)
    assert ("no violations_&lt;property&gt; columns" in text) == (not has_violations)
    # The cost table's mean final cost per noise level is the runs table's (4 digits).
    runs = pd.concat(pd.read_parquet(f) for f in sorted((small_dataset / "runs").glob("*")))
    for mean in runs.groupby("sensing.noise_sigma")["final_cost"].mean():
        assert f"<td>{mean:.4g}</td>" in text
    # Nothing depends on the clock or on the output name: the same bytes again.
    again = write_report(small_dataset, tmp_path / "again.html").read_bytes()
    assert again == out.read_bytes()


def _augmented(src: Path, dst: Path) -> Path:
    """The small dataset plus protocol counters, violations and one errored run."""
    shutil.copytree(src, dst)
    files = sorted((dst / "runs").glob("*.parquet"))
    for k, f in enumerate(files):
        df = pq.read_table(f).to_pandas()
        df["episodes_started"] = k + 1
        df["episodes_succeeded"] = k
        df["time_to_resolution_mean"] = 2.0 + k
        df["violations_single_helper"] = int(k == 3)
        pq.write_table(pa.Table.from_pandas(df, preserve_index=False), f)
    err = pq.read_table(files[0]).to_pandas().iloc[:1].copy()
    err["run_id"] = 99
    err["status"] = "error"
    err["error"] = "ValueError: <boom> & co"
    for c in ("final_cost", "no_help_final_cost"):
        err[c] = np.nan
    pq.write_table(
        pa.Table.from_pandas(err, preserve_index=False), dst / "runs" / "run-000099.parquet"
    )
    (dst / "runs" / ".tmp-run-000100.parquet.77").write_bytes(b"partial")
    return reseal(dst)


def test_report_with_protocol_columns_and_an_error(small_dataset: Path, tmp_path: Path) -> None:
    d = _augmented(small_dataset, tmp_path / "aug")
    text = write_report(d, tmp_path / "r.html").read_text(encoding="utf-8")
    _assert_self_contained(text)
    assert "no protocol columns" not in text
    assert "episodes_started" in text and "success_rate (%)" in text
    assert "single_helper" in text  # the per-property violation table
    assert f"desim replay {d} 99" in text
    assert "ValueError: &lt;boom&gt; &amp; co" in text  # escaped, not raw HTML
    assert "<boom>" not in text
    assert "5 runs (error: 1, ok: 4)" in text


def test_report_without_varying_parameters_shows_distributions(
    small_dataset: Path, tmp_path: Path
) -> None:
    """Two runs of one configuration, written by an engine without protocol counters."""
    d = tmp_path / "one"
    for table in ("runs", "events", "timeseries", "detector", "messages"):
        (d / table).mkdir(parents=True)
        for f in sorted((small_dataset / table).glob("run-00000[01].parquet")):
            shutil.copy(f, d / table / f.name)
    for f in (d / "runs").glob("*.parquet"):
        t = pq.read_table(f)
        old = [c for c in t.column_names if c.startswith(_PROTOCOL_PREFIXES)]
        pq.write_table(t.drop_columns(old), f)
    reseal(d)
    text = write_report(d, tmp_path / "one.html").read_text(encoding="utf-8")
    assert "no parameter varies" in text
    assert "no protocol columns" in text and "no violations_&lt;property&gt; columns" in text
    assert "<img" in text
    _assert_self_contained(text)


def test_report_of_nothing_is_an_error(tmp_path: Path) -> None:
    (tmp_path / "empty" / "runs").mkdir(parents=True)
    with pytest.raises(ValueError, match="dataset_dir"):
        write_report(tmp_path / "empty", tmp_path / "x.html")
    assert not (tmp_path / "x.html").exists()


def test_a_one_run_report_prints_no_interval_of_one_sample(
    small_dataset: Path, tmp_path: Path
) -> None:
    """One run: a bootstrap has nothing to resample, so no "351.4 [351.4, 351.4]"."""
    d = tmp_path / "single"
    for table in ("runs", "events", "timeseries", "detector", "messages"):
        (d / table).mkdir(parents=True)
        for f in sorted((small_dataset / table).glob("run-000000.parquet")):
            shutil.copy(f, d / table / f.name)
    reseal(d)
    text = re.sub(r'src="[^"]*"', "", write_report(d, tmp_path / "1.html").read_text())
    assert "1 runs (ok: 1)" in text
    for v, lo, hi in re.findall(r"(-?[\d.e+-]+) \[(-?[\d.e+-]+), (-?[\d.e+-]+)\]", text):
        assert not (v == lo == hi), f"{v} [{lo}, {hi}]"
    assert "nan" not in text
