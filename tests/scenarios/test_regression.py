"""A shrunk counterexample written as a test file or TOML (scenarios.regression).

The end-to-end path (shrink, write, collect, run) is in test_shrink.py; here the writer is
fed a hand-made result, so every variant branch is reached without shrinking anything.
"""

from __future__ import annotations

import ast

import numpy as np
import pytest

from scenarios.loader import load, load_dict
from scenarios.regression import RECOMMENDED, regression_test_source, scenario_toml
from scenarios.shrink import ShrinkResult

BASE = {
    "name": "tiny",
    "seed": 3,
    "fleet": {"positions": [[0.2, 0.2], [0.8, 0.8], [0.5, 0.1]]},
    "timing": {"duration": 2.0},
    "faults": [{"vehicle": 0, "kind": "stuck", "start": 0.5, "end": 1.5}],
    "network": {"loss": 0.1, "partitions": [{"start": 0.2, "end": 0.9, "groups": [[0], [1]]}]},
}


def result(variant: str, run_index: int | None = 4) -> ShrinkResult:
    sc = load_dict({**BASE, "protocol": {"variant": variant}}, "tiny")
    return ShrinkResult(
        property="double_point", original=sc, shrunk=sc, root_seed=11, run_index=run_index,
        run_id=4, simulations=9, violations=tuple(f"t={t} violation" for t in range(8)),
        trace=("a", "b"), label="tiny",
    )  # fmt: skip


@pytest.mark.parametrize("name", ["paper-fig1", "paper-fig5", "random"])
def test_scenario_toml_round_trips(name, tmp_path):
    sc = load(name)
    path = tmp_path / "s.toml"
    path.write_text(scenario_toml(sc))
    assert load(str(path)) == sc


def test_scenario_toml_round_trips_faults_and_partitions(tmp_path):
    sc = load_dict(BASE, "tiny")
    path = tmp_path / "s.toml"
    path.write_text(scenario_toml(sc))
    assert load(str(path)) == sc


def _asserts(source: str) -> list[str]:
    tree = ast.parse(source)
    return [ast.unparse(n.test) for n in ast.walk(tree) if isinstance(n, ast.Assert)]


@pytest.mark.parametrize("variant", ["paper", "hardened"])
def test_a_kept_variant_asserts_its_flaw_and_the_clean_variants_clean(variant):
    src = regression_test_source(result(variant), clean={RECOMMENDED: True, "other": False})
    assert _asserts(src) == [f"_violations('{variant}') > 0", f"_violations('{RECOMMENDED}') == 0"]
    assert f"def test_double_point_{variant}() -> None:" in src


def test_a_recommended_variant_counterexample_is_a_test_that_fails_until_fixed():
    src = regression_test_source(result(RECOMMENDED))
    assert _asserts(src) == [f"_violations('{RECOMMENDED}') == 0"]
    assert "fails until it is fixed" in src


@pytest.mark.parametrize(
    ("run_index", "seq"),
    [(4, np.random.SeedSequence(11, spawn_key=(4,))), (None, np.random.SeedSequence(11))],
)
def test_the_file_rebuilds_the_scenario_and_the_seed_sequence(run_index, seq):
    src = regression_test_source(result("paper", run_index))
    ns: dict = {}
    tree = ast.parse(src)
    # Execute only the module-level constants (the imports and SCENARIO / SEED_SEQUENCE).
    keep = [n for n in tree.body if isinstance(n, ast.Import | ast.ImportFrom | ast.Assign)]
    exec(compile(ast.Module(body=keep, type_ignores=[]), "<regression>", "exec"), ns)
    assert load_dict(ns["SCENARIO"], "again") == result("paper").shrunk
    assert ns["SEED_SEQUENCE"].entropy == seq.entropy
    assert ns["SEED_SEQUENCE"].spawn_key == seq.spawn_key
    # Only the last five violation lines are shown, with a count of the rest.
    assert "... 3 earlier" in src and "t=7 violation" in src and "t=2 violation" not in src
