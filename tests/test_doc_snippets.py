"""The Python examples of README.md and docs/ run.

A ```python block directly preceded by a line `<!-- test -->` is executed, in a fresh namespace,
from a scratch directory that sees the repository's configs/, benchmarks/ and pretrained/ (so
the snippet runs as it would from the repository root, and its runs/ land in the scratch
directory). Snippets keep their budgets tiny so the whole file runs in seconds.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BLOCK = re.compile(r"<!-- test -->\n```python\n(.*?)\n```", re.S)


def snippets() -> list[tuple[str, str]]:
    out = []
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]:
        text = path.read_text()
        for m in BLOCK.finditer(text):
            line = text[: m.start()].count("\n") + 1
            out.append((f"{path.relative_to(ROOT)}:{line}", m.group(1)))
    return out


SNIPPETS = snippets()


def test_there_are_snippets_to_run():
    assert len(SNIPPETS) >= 4
    assert any(name.startswith("README.md") for name, _ in SNIPPETS)


@pytest.mark.parametrize(("name", "code"), SNIPPETS, ids=[n for n, _ in SNIPPETS])
def test_snippet_runs(name, code, tmp_path, monkeypatch):
    for sub in ("configs", "benchmarks", "pretrained"):
        (tmp_path / sub).symlink_to(ROOT / sub)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    exec(compile(code, name, "exec"), {"__name__": "__snippet__"})
    assert os.getcwd() == str(tmp_path)
