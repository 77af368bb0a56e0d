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
