"""Algorithm name -> where its Config, train() and policy loader live.

Modules are imported lazily so `tdrl --help` stays fast and an algorithm whose optional
dependencies are missing does not break the others.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from tdrl.errors import UserError
from tdrl.utils import did_you_mean


@dataclass(frozen=True)
class AlgoSpec:
    name: str
    module: str
    summary: str
    config: str = "Config"
    train: str = "train"
    load_policy: str = "load_policy"

    def load_module(self) -> ModuleType:
        try:
            return importlib.import_module(self.module)
        except ModuleNotFoundError as e:
            if e.name and e.name.startswith("tdrl"):
                raise UserError(f"algorithm '{self.name}' is not available in this tdrl build "
                                f"(module {e.name} missing)") from e
            raise UserError(f"algorithm '{self.name}' needs the missing package '{e.name}'; "
                            f"pip install {e.name}") from e

    def config_cls(self) -> type:
        return getattr(self.load_module(), self.config)

    def train_fn(self) -> Any:
        return getattr(self.load_module(), self.train)

    def policy_loader(self) -> Any:
        return getattr(self.load_module(), self.load_policy)

    def available(self) -> bool:
        try:
            self.load_module()
        except UserError:
            return False
        return True


ALGOS: dict[str, AlgoSpec] = {spec.name: spec for spec in (
    AlgoSpec("q_iteration", "tdrl.algos.tabular", "Q-iteration: dynamic programming on a known model",
             config="QIterationConfig", train="train_q_iteration"),
    AlgoSpec("q_learning", "tdrl.algos.tabular", "tabular Q-learning from samples, ε-greedy",
             config="QLearningConfig", train="train_q_learning"),
    AlgoSpec("dqn", "tdrl.algos.dqn", "Deep Q-Network (Mnih et al. 2013/2015) + Double, dueling, "
             "n-step, prioritised replay"),
    AlgoSpec("ddpg", "tdrl.algos.ddpg", "Deep Deterministic Policy Gradient (Lillicrap et al.)"),
    AlgoSpec("td3", "tdrl.algos.td3", "Twin Delayed DDPG (Fujimoto et al. 2018)"),
    AlgoSpec("sac", "tdrl.algos.sac", "Soft Actor-Critic with entropy tuning (Haarnoja et al.)"),
    AlgoSpec("vpg", "tdrl.algos.vpg", "vanilla policy gradient: R(τ), reward-to-go, advantage"),
    AlgoSpec("ppo", "tdrl.algos.ppo", "Proximal Policy Optimisation, clipped surrogate"),
    AlgoSpec("ga_ddpg", "tdrl.algos.ga_ddpg", "goal-auxiliary DDPG for 6D grasping (Wang et al.)"),
)}


def get_algo(name: str) -> AlgoSpec:
    if name not in ALGOS:
        raise UserError(f"unknown algorithm '{name}'{did_you_mean(name, ALGOS)}; "
                        f"choose one of: {', '.join(ALGOS)}")
    spec = ALGOS[name]
    spec.load_module()
    return spec


def config_dirs() -> list[Path]:
    """Where presets are looked up: $TDRL_CONFIGS, the package's `configs`, the repo's."""
    import os

    here = Path(__file__).resolve().parent
    dirs = [Path(p) for p in os.environ.get("TDRL_CONFIGS", "").split(os.pathsep) if p]
    dirs += [here.parent.parent / "configs", here / "configs"]  # a checkout's, then a wheel's
    seen, out = set(), []
    for d in dirs:
        if d.is_dir() and d.resolve() not in seen:
            seen.add(d.resolve())
            out.append(d)
    return out


def preset_name(env_id: str) -> str:
    return env_id.replace("/", "-") + ".yaml"


def find_preset(algo: str, env_id: str) -> Path | None:
    for d in config_dirs():
        path = d / algo / preset_name(env_id)
        if path.is_file():
            return path
    return None


def list_presets() -> dict[str, list[str]]:
    found: dict[str, set[str]] = {}
    for d in config_dirs():
        for path in sorted(d.glob("*/*.yaml")):
            found.setdefault(path.parent.name, set()).add(path.stem)
    return {k: sorted(v) for k, v in sorted(found.items())}
