"""The README's quick start and protocol diagram stay true to the code."""

from __future__ import annotations

import re
from pathlib import Path

from protocol.diagram import docs_block

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_shows_the_paper_diagram_drawn_from_the_table() -> None:
    text = README.read_text()
    assert docs_block("paper") in text


def test_quick_start_is_exactly_two_commands_install_run_and_test() -> None:
    text = README.read_text()
    block = re.search(r"<!-- quickstart:begin -->(.*?)<!-- quickstart:end -->", text, re.S)
    assert block is not None
    cmds = [ln for ln in block.group(1).splitlines() if ln.startswith(("pip", "python", "desim"))]
    assert len(cmds) == 2
    assert "desim run paper-fig5" in cmds[0] and "pytest" in cmds[1]


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", README.read_text(), re.S)


def test_inline_files_are_the_files_they_name() -> None:
    """A ```toml block opening with ``# path`` shows that file whole, as it is."""
    shown = [b for b in _blocks("toml") if b.startswith("# ") and "/" in b.splitlines()[0]]
    assert shown, "expected the README to show examples/noise-loss.toml"
    for block in shown:
        first, _, body = block.partition("\n")
        path = README.parent / first.removeprefix("# ").strip()
        assert path.is_file(), path
        assert body == path.read_text(), f"the README's copy of {path.name} differs from it"
