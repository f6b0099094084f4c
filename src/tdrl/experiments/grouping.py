"""Which runs are seeds of the same experiment: same algorithm, same resolved config but the seed.

`tdrl plot` and `tdrl report` both group this way, so two runs that differ only in
`env_kwargs` (or any other field) are never averaged together.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tdrl.run import read_run_config


@dataclass
class RunGroup:
    """Runs whose resolved configs agree in every field but `seed`."""

    algo: str
    config: dict[str, Any]
    """The shared resolved config, without `seed`."""
    run_dirs: list[Path] = field(default_factory=list)
    seeds: list[int] = field(default_factory=list)
    differs: dict[str, Any] = field(default_factory=dict)
    """The fields (and this group's values) in which the groups being compared differ."""

    @property
    def env(self) -> str:
        return str(self.config.get("env"))

    def seeds_text(self) -> str:
        """'5 seeds' when every run has its own seed; otherwise say that seeds repeat."""
        n, distinct = len(self.seeds), sorted(set(self.seeds))
        if n == len(distinct):
            return f"{n} seed{'s' if n > 1 else ''}"
        return f"{n} runs of seed{'s' if len(distinct) > 1 else ''} {', '.join(map(str, distinct))}"

    def label(self) -> str:
        extra = ", ".join(f"{k}={_short(v)}" for k, v in self.differs.items() if k != "env")
        base = f"{self.algo} on {self.env}"
        return f"{base}, {extra}" if extra else base


def config_key(algo: str, cfg: dict[str, Any]) -> str:
    """A canonical text of (algo, config minus seed): equal keys mean the same experiment."""
    rest = {k: v for k, v in cfg.items() if k != "seed"}
    return json.dumps([algo, rest], sort_keys=True, default=str)


def group_runs(run_dirs: Iterable[Path]) -> list[RunGroup]:
    """Group run dirs (in first-seen order) by algorithm and config minus the seed."""
    groups: dict[str, RunGroup] = {}
    for run_dir in run_dirs:
        algo, cfg = read_run_config(Path(run_dir))
        key = config_key(algo, cfg)
        if key not in groups:
            groups[key] = RunGroup(algo, {k: v for k, v in cfg.items() if k != "seed"})
        groups[key].run_dirs.append(Path(run_dir))
        groups[key].seeds.append(int(cfg.get("seed", 0)))
    out = list(groups.values())
    _mark_differences(out)
    return out


def _mark_differences(groups: Sequence[RunGroup]) -> None:
    """Fill `differs` with the fields that tell the groups apart (algo counts as a field)."""
    if len(groups) < 2:
        return
    names = sorted({k for g in groups for k in g.config})
    varying = [k for k in names
               if len({json.dumps(g.config.get(k), sort_keys=True, default=str) for g in groups}) > 1]
    for g in groups:
        g.differs = {k: g.config.get(k) for k in varying}


def _short(value: Any) -> str:
    if isinstance(value, dict):
        return "{" + ",".join(f"{k}={v}" for k, v in value.items()) + "}"
    if isinstance(value, (list, tuple)):
        return ",".join(map(str, value))
    return f"{value:g}" if isinstance(value, float) else str(value)
