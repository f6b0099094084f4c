"""User-facing text speaks of the software and its measured results, not of how it was made.

README, BENCHMARKS, CHANGELOG, docs, docstrings and comments, presets, benchmark pages and
records, pretrained READMEs and constraints.txt must not say "session 3", "this session",
"the issue", "other engineers" or "this machine": a reader has none of those.
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PATTERN = re.compile(r"sessions? [0-9]+|this session|the issue('s)? |other engineers|this machine", re.I)
TREES = ["README.md", "BENCHMARKS.md", "CHANGELOG.md", "docs", "src", "configs", "benchmarks",
         "pretrained", "constraints.txt"]
SUFFIXES = {".md", ".py", ".yaml", ".yml", ".txt", ".json", ".toml", ".cfg", ".ini", ""}
SKIP_PARTS = {"__pycache__", ".egg-info", "_build", "site"}
# files still being rewritten may be listed here until they are clean (none at present)
PENDING: set[str] = set()


def files() -> list[Path]:
    out = []
    for name in TREES:
        path = ROOT / name
        candidates = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
        for p in candidates:
            if p.suffix in SUFFIXES and not any(part.endswith(tuple(SKIP_PARTS)) for part in p.parts):
                out.append(p)
    return out


def hits(text: str) -> list[str]:
    return [f"{i}: {line.strip()[:120]}" for i, line in enumerate(text.splitlines(), 1)
            if PATTERN.search(line)]


def test_no_development_history_in_user_facing_text():
    found = {}
    for path in files():
        rel = path.relative_to(ROOT).as_posix()
        if rel in PENDING:
            continue
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            continue
        if lines := hits(text):
            found[rel] = lines[:5]
    report = "\n".join(f"{rel}:{line}" for rel, lines in found.items() for line in lines)
    assert not found, "development-history words in user-facing text:\n" + report


def test_the_pattern_catches_what_it_should():
    for bad in ["measured in session 12", "Sessions 7 and 8", "as the issue asks", "the issue's target",
                "other engineers' jobs", "on this machine", "this session's code"]:
        assert hits(bad), bad
    for good in ["a session of training", "issue a warning", "the machine kind", "engineering"]:
        assert not hits(good), good
