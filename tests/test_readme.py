"""The README's API example runs as written (a real InvertedPendulum-v5 loop), one statement a line."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_example_runs(capsys):
    pytest.importorskip("mujoco")
    text = README.read_text()
    marker = "<!-- the block below is executed by tests/test_readme.py -->"
    assert marker in text
    block = re.search(r"```python\n(.*?)```", text.split(marker, 1)[1], re.S).group(1)
    assert len(block.strip().splitlines()) <= 32
    lines = [node.lineno for node in ast.walk(ast.parse(block)) if isinstance(node, ast.stmt)]
    assert len(lines) == len(set(lines)), "the README example puts two statements on one line"
    exec(compile(block, str(README), "exec"), {"__name__": "readme_example"})
    out = capsys.readouterr().out
    assert re.search(r"b=\d points=\d+ loss_actor=-?\d", out), out
