"""Shared pieces of the sweep tests: a tiny spec, a TOML writer for it, sorted tables.

Every sweep built from :data:`SPEC` runs 3 random vehicles for 3 s (a few ms a run).
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

TINY = ["fleet.count=3", "timing.duration=3.0"]
SPEC = {
    "name": "tiny",
    "base": "random",
    "set": TINY,
    "seed": 42,
    "replications": 100,
    "baseline": False,
    "recording": {"interval": 1.0},
    "factors": {
        "network.loss": [0.0, 0.1],
        "detector.deadband": {"dist": "uniform", "low": 0.0, "high": 0.002},
    },
    "swarm": {"features": ["faults", "noise"], "p": 0.5},
}


def spec_toml(spec: dict) -> str:
    """A minimal TOML writer for the spec tables used here (quoted dotted keys)."""

    def value(v: object) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f'"{k}" = {value(x)}' for k, x in v.items()) + " }"
        return repr(v)

    head = [f'"{k}" = {value(v)}' for k, v in spec.items() if not isinstance(v, dict)]
    tables = [
        f"[{k}]\n" + "\n".join(f'"{kk}" = {value(vv)}' for kk, vv in v.items())
        for k, v in spec.items()
        if isinstance(v, dict)
    ]
    return "\n".join(head) + "\n" + "\n".join(tables) + "\n"


def write_spec(tmp: Path, spec: dict, name: str = "spec.toml") -> Path:
    path = tmp / name
    path.write_text(spec_toml(spec))
    return path


def read_table(out: Path, name: str) -> pd.DataFrame:
    """One table of a dataset directory in a fixed row order (shards come in any order)."""
    df = pd.read_parquet(out / name)
    keys = ["run_id"] + [k for k in ("seq", "message_id", "copy", "t", "vehicle") if k in df]
    return df.sort_values(keys).reset_index(drop=True)


def leftovers(out: Path) -> list[Path]:
    """Files a reader must never see: writer temporaries and underscore files."""
    return [p for p in out.rglob("*") if p.name.startswith((".tmp", "_"))]
