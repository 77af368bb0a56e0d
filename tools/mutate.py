"""Single-point mutation testing of one module against its own tests.

    python tools/mutate.py desim/detector.py            # its tests: tests/desim/test_detector.py
    python tools/mutate.py protocol/machine.py -j 2     # two mutants at a time
    python tools/mutate.py scenarios/runner.py --tests tests/scenarios/test_runner.py
    python tools/mutate.py desim/polygon.py --list      # the mutants, nothing run

Each mutant changes one place of the module: a comparison flipped (``<`` and ``<=``,
``==`` and ``!=``, ``in`` and ``not in``, ``is`` and ``is not``), ``and`` and ``or``
swapped, ``+``/``-`` and ``*``/``/`` swapped, ``not`` dropped, a number changed (``n``
to ``n + 1``, ``x`` to ``2 x``, ``0.0`` to ``1.0``), ``True`` and ``False`` swapped, a
statement replaced by ``pass`` (an assignment, a call, a ``raise``, a ``return``, an
``append``...).  The module's tests run against each mutant in a private copy of the
repository (the checkout itself is never modified, so a sweep or a test run there is
not disturbed); a mutant is *killed* when they fail or time out, *survives* otherwise.

Mutants judged equivalent (no test could tell them apart: a bound never reached, a
cache size) are listed in ``tools/mutation.toml`` with a one-line reason; they are
reported apart and do not count against the score, so a later run shows only new
survivors.  The score is killed / (mutants - equivalent).  Not part of CI: a module
takes minutes (a pytest start per mutant).  ``--json FILE`` writes the full result.
"""

from __future__ import annotations

import argparse
import ast
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / "tools" / "mutation.toml"
PACKAGES = ("protocol", "desim", "scenarios", "analysis", "tests", "examples", "docs", "tools")

_CMP_SWAP = {
    ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt,
    ast.Eq: ast.NotEq, ast.NotEq: ast.Eq, ast.In: ast.NotIn, ast.NotIn: ast.In,
    ast.Is: ast.IsNot, ast.IsNot: ast.Is,
}  # fmt: skip
_BIN_SWAP = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult}


@dataclass(frozen=True)
class Mutant:
    """One change: where (1-based line, 0-based columns), what, and its id.

    The id names the enclosing function or class and hashes the change with its rank
    among identical changes there, not its line: edits elsewhere in the module leave
    the ids (and so the list of equivalent mutants) valid.
    """

    line: int
    col: int
    end_line: int
    end_col: int
    kind: str
    replacement: str
    original: str
    scope: str = "<module>"
    rank: int = 0

    @property
    def id(self) -> str:
        key = f"{self.scope}|{self.kind}|{self.original}|{self.replacement}|{self.rank}"
        return f"{self.scope}:{self.kind}:{hashlib.sha256(key.encode()).hexdigest()[:8]}"


def _skipped_nodes(tree: ast.AST) -> set[int]:
    """Ids of nodes with nothing to test: annotations, ``__all__``, docstrings,
    ``if TYPE_CHECKING:`` blocks."""
    roots: list[ast.AST] = []
    for n in ast.walk(tree):
        if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef):
            roots += [n.returns] if n.returns is not None else []
            a = n.args
            roots += [x.annotation for x in (*a.posonlyargs, *a.args, *a.kwonlyargs)
                      if x.annotation is not None]  # fmt: skip
            roots += [x.annotation for x in (a.vararg, a.kwarg) if x and x.annotation]
        elif isinstance(n, ast.AnnAssign):
            roots.append(n.annotation)
        elif isinstance(n, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "__all__" for t in n.targets
        ):
            roots.append(n)
        elif isinstance(n, ast.If) and "TYPE_CHECKING" in ast.unparse(n.test):
            roots.append(n)
        elif _docstring(n):
            roots.append(n)
    return {id(x) for r in roots for x in ast.walk(r)}


def _docstring(node: ast.AST) -> bool:
    return (
        isinstance(node, ast.Expr)
        and isinstance(node.value, ast.Constant)
        and isinstance(node.value.value, str)
    )


def mutants(source: str) -> list[Mutant]:
    """Every single-point mutant of ``source``, in source order."""
    tree = ast.parse(source)
    skipped = _skipped_nodes(tree)
    lines = source.splitlines()
    out: list[Mutant] = []

    def seg(n: ast.AST) -> str:
        return ast.get_source_segment(source, n) or ""

    def add(n: ast.AST, kind: str, new: ast.AST | str) -> None:
        text = new if isinstance(new, str) else f"({ast.unparse(new)})"
        if "no mutate" in lines[n.lineno - 1]:
            return
        out.append(
            Mutant(n.lineno, n.col_offset, n.end_lineno or n.lineno, n.end_col_offset or 0,
                   kind, text, seg(n))
        )  # fmt: skip

    for n in ast.walk(tree):
        if not hasattr(n, "lineno") or id(n) in skipped:
            continue
        if isinstance(n, ast.Compare):
            for k, op in enumerate(n.ops):
                if type(op) in _CMP_SWAP:
                    m = ast.Compare(n.left, list(n.ops), n.comparators)
                    m.ops[k] = _CMP_SWAP[type(op)]()
                    add(n, f"cmp-{type(op).__name__}", m)
        elif isinstance(n, ast.BoolOp):
            other = ast.Or() if isinstance(n.op, ast.And) else ast.And()
            add(n, f"bool-{type(n.op).__name__}", ast.BoolOp(other, n.values))
        elif isinstance(n, ast.BinOp) and type(n.op) in _BIN_SWAP:
            if isinstance(n.left, ast.Constant) and isinstance(n.left.value, str):
                continue  # string formatting / concatenation
            add(
                n, f"bin-{type(n.op).__name__}", ast.BinOp(n.left, _BIN_SWAP[type(n.op)](), n.right)
            )
        elif isinstance(n, ast.UnaryOp) and isinstance(n.op, ast.Not):
            add(n, "not", n.operand)
        elif isinstance(n, ast.Constant) and type(n.value) in (int, float, bool):
            v = n.value
            if isinstance(v, bool):
                new = repr(not v)
            elif isinstance(v, int):
                new = repr(v + 1)
            else:
                new = repr(v * 2.0 if v != 0.0 else 1.0)
            add(n, "const", new)
        elif isinstance(n, ast.Expr | ast.Assign | ast.AugAssign | ast.Raise | ast.Return):
            if not (isinstance(n, ast.Return) and n.value is None):
                add(n, f"del-{type(n).__name__}", "pass")
    out.sort(key=lambda m: (m.line, m.col, m.kind, m.replacement))
    scopes = _scopes(tree)
    seen: dict[tuple[str, ...], int] = {}
    ranked = []
    for m in out:
        scope = next((q for a, b, q in scopes if a <= m.line <= b), "<module>")
        key = (scope, m.kind, m.original, m.replacement)
        seen[key] = seen.get(key, -1) + 1
        ranked.append(replace(m, scope=scope, rank=seen[key]))
    return ranked


def _scopes(tree: ast.AST) -> list[tuple[int, int, str]]:
    """(first line, last line, dotted name) of every def and class, innermost first."""
    out: list[tuple[int, int, str]] = []

    def walk(node: ast.AST, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                name = f"{prefix}{child.name}"
                out.append((child.lineno, child.end_lineno or child.lineno, name))
                walk(child, name + ".")
            else:
                walk(child, prefix)

    walk(tree, "")
    return sorted(out, key=lambda s: s[1] - s[0])  # the innermost scope matches first


def apply(source: str, m: Mutant) -> str:
    """``source`` with mutant ``m`` spliced in (the rest byte for byte)."""
    lines = source.splitlines(keepends=True)
    start = sum(len(x) for x in lines[: m.line - 1]) + _byte_to_char(lines[m.line - 1], m.col)
    end = sum(len(x) for x in lines[: m.end_line - 1]) + _byte_to_char(
        lines[m.end_line - 1], m.end_col
    )
    return source[:start] + m.replacement + source[end:]


def _byte_to_char(line: str, col: int) -> int:
    return len(line.encode()[:col].decode(errors="ignore"))


def default_tests(module: str) -> list[str]:
    path = Path(module)
    own = ROOT / "tests" / path.parts[0] / f"test_{path.stem.lstrip('_')}.py"
    return [str(own.relative_to(ROOT))] if own.is_file() else []


def _config() -> dict:
    return tomllib.loads(CONFIG.read_text()) if CONFIG.is_file() else {}


def _copy_tree(dst: Path) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".hypothesis", "out")
    for pkg in PACKAGES:
        if (ROOT / pkg).is_dir():
            shutil.copytree(ROOT / pkg, dst / pkg, ignore=ignore)
    for f in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / f, dst / f)


def _pytest(tree: Path, tests: list[str], timeout: float) -> str:
    env = {**os.environ, "PYTHONPATH": str(tree), "PYTHONDONTWRITEBYTECODE": "1"}
    cmd = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", "-p",
           "no:randomly", "--no-header", *tests]  # fmt: skip
    try:
        r = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return "timeout"
    return "survived" if r.returncode == 0 else "killed"


def run(module: str, tests: list[str], jobs: int, only: str | None) -> dict:
    source = (ROOT / module).read_text()
    found = mutants(source)
    if only:
        found = [m for m in found if only in m.id]
    equivalent = {e["id"]: e["reason"] for e in _config().get("equivalent", [])
                  if e["module"] == module}  # fmt: skip
    with tempfile.TemporaryDirectory(prefix="desim-mutate-") as tmp:
        trees = [Path(tmp) / f"tree{k}" for k in range(jobs)]
        for t in trees:
            _copy_tree(t)
        t0 = time.perf_counter()
        if _pytest(trees[0], tests, timeout=3600) != "survived":
            raise SystemExit(f"mutate: {' '.join(tests)} fail on the unmutated code")
        budget = max(30.0, 4 * (time.perf_counter() - t0))
        results: dict[str, str] = {}
        free = list(trees)

        def one(m: Mutant) -> tuple[Mutant, str]:
            tree = free.pop()
            try:
                (tree / module).write_text(apply(source, m))
                return m, _pytest(tree, tests, budget)
            finally:
                (tree / module).write_text(source)
                free.append(tree)

        with ThreadPoolExecutor(jobs) as pool:
            for k, (m, outcome) in enumerate(pool.map(one, found), 1):
                results[m.id] = outcome
                mark = {"killed": ".", "timeout": "t", "survived": "S"}[outcome]
                print(mark, end="" if k % 60 else "\n", flush=True, file=sys.stderr)
    print(file=sys.stderr)
    rows = [{**asdict(m), "id": m.id, "outcome": results[m.id],
             "equivalent": equivalent.get(m.id)} for m in found]  # fmt: skip
    counted = [r for r in rows if r["equivalent"] is None]
    killed = sum(r["outcome"] != "survived" for r in counted)
    return {
        "module": module,
        "tests": tests,
        "mutants": len(rows),
        "equivalent": len(rows) - len(counted),
        "killed": killed,
        "survived": len(counted) - killed,
        "score": killed / len(counted) if counted else 1.0,
        "rows": rows,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("module", help="a module path, e.g. desim/detector.py")
    ap.add_argument("--tests", nargs="+", help="test files (default: the module's own)")
    ap.add_argument("-j", "--jobs", type=int, default=1, help="mutants run at once")
    ap.add_argument("--only", help="run only mutants whose id contains this text")
    ap.add_argument("--list", action="store_true", help="print the mutants, run nothing")
    ap.add_argument("--json", type=Path, help="write the full result here")
    args = ap.parse_args(argv)
    module = args.module
    if not (ROOT / module).is_file():
        print(f"mutate: module {module!r}: no such file under {ROOT}", file=sys.stderr)
        return 2
    source = (ROOT / module).read_text()
    if args.list:
        for m in mutants(source):
            print(f"{m.id}  {m.original!r} -> {m.replacement!r}")
        return 0
    configured = _config().get("tests", {}).get(module)
    tests = args.tests or configured or default_tests(module)
    if not tests:
        print(f"mutate: module {module!r}: no tests found; pass --tests", file=sys.stderr)
        return 2
    if args.jobs < 1:
        print(f"mutate: --jobs {args.jobs}: must be >= 1", file=sys.stderr)
        return 2
    res = run(module, tests, args.jobs, args.only)
    print(
        f"{module}: {res['mutants']} mutants, {res['equivalent']} equivalent, "
        f"{res['killed']} killed, {res['survived']} survived: score {res['score']:.1%}"
    )
    for r in res["rows"]:
        if r["outcome"] == "survived" and r["equivalent"] is None:
            print(f"  survived {r['id']}  {r['original']!r} -> {r['replacement']!r}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
