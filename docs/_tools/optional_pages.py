"""mkdocs hook: drop nav entries of pages that are still being written.

The pages in OPTIONAL are listed in mkdocs.yml's nav so that they appear as soon as their file
lands in docs/; until then the entry is removed here, so `mkdocs build --strict` still passes.
Any other missing page stays an error.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

OPTIONAL = {"custom_envs.md", "export.md", "videos.md", "sweeps.md", "design.md"}


def _prune(items: list[Any], docs_dir: Path) -> list[Any]:
    kept = []
    for item in items:
        if isinstance(item, dict):
            (title, value), = item.items()
            if isinstance(value, list):
                value = _prune(value, docs_dir)
                if not value:
                    continue
            elif isinstance(value, str) and value in OPTIONAL and not (docs_dir / value).exists():
                continue
            kept.append({title: value})
        elif isinstance(item, str) and item in OPTIONAL and not (docs_dir / item).exists():
            continue
        else:
            kept.append(item)
    return kept


def on_config(config: Any, **kwargs: Any) -> Any:
    if config.get("nav"):
        config["nav"] = _prune(config["nav"], Path(config["docs_dir"]))
    return config
