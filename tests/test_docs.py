"""The documentation site builds with --strict, and its generated pages are current."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "docs" / "_tools"))


@pytest.mark.skipif(importlib.util.find_spec("mkdocs") is None,
                    reason="needs the docs extra: pip install -e '.[docs]'")
def test_site_builds_strict(tmp_path):
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir",
                           str(tmp_path / "site")], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=300)
    warnings = [line for line in (proc.stdout + proc.stderr).splitlines()
                if line.startswith(("WARNING", "ERROR"))]
    report = "\n".join(warnings or [proc.stderr[-3000:]])
    assert proc.returncode == 0, "mkdocs build --strict failed:\n" + report
    for page in ("index.html", "tabular/index.html", "api/index.html", "cli/index.html",
                 "benchmarks/index.html", "results/ga_ddpg/index.html"):
        assert (tmp_path / "site" / page).is_file(), page
    api = (tmp_path / "site" / "api" / "index.html").read_text()
    for name in ("tdrl.api.train", "tdrl.api.evaluate", "tdrl.api.load", "tdrl.algos.sac",
                 "tdrl.algos.tabular.q_iteration", "tdrl.envs.gridworld.GridWorld"):
        assert name in api, f"{name} missing from the API reference"


def test_cli_reference_equals_the_parsers(monkeypatch):
    import cli_reference

    monkeypatch.setenv("COLUMNS", cli_reference.WIDTH)
    committed = (ROOT / "docs" / "cli.md").read_text()
    assert cli_reference.render() == committed, (
        "docs/cli.md differs from `tdrl ... --help`: run `python docs/_tools/cli_reference.py`")


def test_pending_pages_leave_the_nav_until_they_exist(tmp_path):
    import optional_pages

    (tmp_path / "index.md").write_text("# x")
    (tmp_path / "videos.md").write_text("# v")
    nav = [{"Home": "index.md"}, {"Guides": [{"Videos": "videos.md"}, {"Export": "export.md"}]},
           {"Sweeps": "sweeps.md"}, {"Missing": "typo.md"}]
    pruned = optional_pages._prune(nav, tmp_path)
    assert pruned == [{"Home": "index.md"}, {"Guides": [{"Videos": "videos.md"}]}, {"Missing": "typo.md"}]


def test_every_page_is_in_the_nav():
    import yaml

    nav = yaml.safe_load((ROOT / "mkdocs.yml").read_text())["nav"]

    def pages(items):
        for item in items:
            value = next(iter(item.values())) if isinstance(item, dict) else item
            yield from pages(value) if isinstance(value, list) else [value]

    listed = set(pages(nav))
    present = {p.relative_to(ROOT / "docs").as_posix() for p in (ROOT / "docs").rglob("*.md")
               if "_tools" not in p.parts}
    assert present <= listed, f"pages not in mkdocs.yml's nav: {sorted(present - listed)}"
