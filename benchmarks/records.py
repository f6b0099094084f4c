"""Benchmark results as data: one JSON record per figure under benchmarks/results/<group>/<name>.json.

    from records import write_record
    write_record("dqn", "cartpole_speed_vs_sb3", title="DQN CartPole-v1 speed vs SB3",
                 metric="speed ratio tdrl / SB3 (env steps/s)", value=2.81, seeds=[0, 1],
                 command="python benchmarks/dqn_vs_sb3.py --task cartpole --seeds 0 1")

`write_record` fills `cpu`, `torch`, `date` and `commit` from the machine it runs on, so a
script only states what it measured. `benchmarks/tables.py` turns the records into
BENCHMARKS.md and docs/benchmarks.md.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

RESULTS_DIR = Path(__file__).resolve().parent / "results"
KEYS = ("id", "title", "metric", "value", "se", "seeds", "n_episodes", "command", "cpu", "torch",
        "date", "commit", "wall_s", "extra")
_NAME = re.compile(r"^[a-z0-9][a-z0-9_.-]*$")


def cpu_name() -> str:
    """The CPU's model name and core count, e.g. 'Intel(R) Xeon(R) Platinum 8481C (2 cores)'."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model} ({os.cpu_count()} cores)"


def torch_version() -> str | None:
    try:
        import torch
    except ImportError:
        return None
    return str(torch.__version__)


def git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).resolve().parent, check=True)
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip() or None


def command_line(drop: tuple[str, ...] = ("--record",)) -> str:
    """This script's command line as a user would type it, without the flags in `drop`."""
    script = Path(sys.argv[0]).resolve()
    try:
        script_text = str(script.relative_to(RESULTS_DIR.parent.parent))
    except ValueError:
        script_text = sys.argv[0]
    args = [a for a in sys.argv[1:] if a not in drop]
    return " ".join(["OMP_NUM_THREADS=1 .venv/bin/python", script_text, *args])


def write_record(group: str, name: str, *, title: str, metric: str, value: float, command: str,
                 se: float | None = None, seeds: list[int] | tuple[int, ...] = (),
                 n_episodes: int | None = None, wall_s: float | None = None,
                 extra: dict[str, Any] | None = None, cpu: str | None = None,
                 torch: str | None = None, date: str | None = None, commit: str | None = None,
                 root: Path = RESULTS_DIR) -> Path:
    """Write benchmarks/results/<group>/<name>.json (atomically) and return its path.

    `cpu`, `torch`, `date` (UTC, YYYY-MM-DD) and `commit` default to this process's values;
    pass them only when recording a figure measured elsewhere.
    """
    for part in (group, name):
        if not _NAME.match(part):
            raise ValueError(f"record group/name must be lower-case words, got {part!r}")
    record = {
        "id": f"{group}/{name}",
        "title": title,
        "metric": metric,
        "value": value,
        "se": se,
        "seeds": list(seeds),
        "n_episodes": n_episodes,
        "command": command,
        "cpu": cpu if cpu is not None else cpu_name(),
        "torch": torch if torch is not None else torch_version(),
        "date": date if date is not None else _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d"),
        "commit": commit if commit is not None else git_commit(),
        "wall_s": wall_s,
        "extra": dict(extra or {}),
    }
    path = Path(root) / group / f"{name}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(record, indent=1, ensure_ascii=False) + "\n")
    tmp.replace(path)
    return path


def load_records(root: Path = RESULTS_DIR) -> list[dict[str, Any]]:
    """Every record under root, sorted by id; a file without the required keys raises ValueError."""
    records = []
    for path in sorted(Path(root).glob("*/*.json")):
        record = json.loads(path.read_text())
        missing = [k for k in KEYS if k not in record]
        if missing:
            raise ValueError(f"{path}: missing keys {', '.join(missing)}")
        records.append(record)
    return sorted(records, key=lambda r: r["id"])
