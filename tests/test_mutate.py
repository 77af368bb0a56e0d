"""tools/mutate.py: the mutants it makes, how it splices them, what it leaves alone."""

from __future__ import annotations

import ast
import importlib.util
import sys
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parent.parent / "tools" / "mutate.py"
_spec = importlib.util.spec_from_file_location("mutate", _PATH)
assert _spec is not None and _spec.loader is not None
mutate = importlib.util.module_from_spec(_spec)
sys.modules["mutate"] = mutate
_spec.loader.exec_module(mutate)

SOURCE = '''"""Module docstring 1 < 2."""
from typing import TYPE_CHECKING

__all__ = ["f"]

if TYPE_CHECKING:
    X = 1


def f(a: int = 3, b: "list[int]" = ()) -> int:
    """Docstring with 0 and True."""
    if a < 2 and not b:
        raise ValueError("a")
    total = a + 1  # no mutate
    total += a * 2.5
    return total == 0.0
'''


def _kinds(source: str) -> list[tuple[int, str, str]]:
    return [(m.line, m.kind, m.replacement) for m in mutate.mutants(source)]


def test_each_operator_class_is_mutated_once_per_place() -> None:
    kinds = _kinds(SOURCE)
    assert (12, "cmp-Lt", "(a <= 2)") in kinds
    assert (12, "bool-And", "(a < 2 or not b)") in kinds
    assert (12, "not", "(b)") in kinds
    assert (12, "const", "3") in kinds  # the 2 in a < 2
    assert (13, "del-Raise", "pass") in kinds
    assert (15, "bin-Mult", "(a / 2.5)") in kinds and (15, "const", "5.0") in kinds
    assert (15, "del-AugAssign", "pass") in kinds
    assert (16, "cmp-Eq", "(total != 0.0)") in kinds and (16, "const", "1.0") in kinds
    assert (10, "const", "4") in kinds  # a default value is behaviour


def test_docstrings_annotations_all_type_checking_and_no_mutate_lines_are_left_alone() -> None:
    lines = {line for line, _, _ in _kinds(SOURCE)}
    assert lines == {10, 12, 13, 15, 16}  # not 1, 4, 7, 11 (docstring) or 14 (no mutate)
    # the annotations "list[int]" and -> int produce nothing on line 10, the default does
    assert {k for line, k, _ in _kinds(SOURCE) if line == 10} == {"const"}


def test_every_mutant_splices_into_valid_python_that_differs_in_one_place() -> None:
    src = (Path(__file__).resolve().parent.parent / "desim" / "detector.py").read_text()
    found = mutate.mutants(src)
    assert len(found) > 50
    ids = [m.id for m in found]
    assert len(set(ids)) == len(ids)  # ids name one mutant each
    original = ast.dump(ast.parse(src))
    for m in found:
        text = mutate.apply(src, m)
        assert ast.dump(ast.parse(text)) != original, m.id
        head = src.splitlines()[: m.line - 1]
        assert text.splitlines()[: m.line - 1] == head  # nothing before the place moved


def test_ids_are_stable_across_edits_elsewhere() -> None:
    a = {m.id for m in mutate.mutants(SOURCE)}
    assert len(a) == len(mutate.mutants(SOURCE))
    shifted = SOURCE.replace("__all__", "Z = 1\n\n__all__")  # every line of f moves down
    b = {m.id for m in mutate.mutants(shifted + "\n\nY = 7\n")}
    assert a <= b and len(b - a) == 4  # Z = 1 and Y = 7: a deletion and a constant each
    assert all(i.startswith("f:") for i in a if "const" in i or "cmp" in i)


def test_bad_arguments_are_one_line_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert mutate.main(["desim/nonexistent.py"]) == 2
    assert "module 'desim/nonexistent.py': no such file" in capsys.readouterr().err
    assert mutate.main(["desim/detector.py", "--jobs", "0"]) == 2
    assert "--jobs 0: must be >= 1" in capsys.readouterr().err
