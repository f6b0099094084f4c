"""tdrl: model-free deep reinforcement learning, faithful to the papers.

Python API (the CLI `tdrl` calls the same functions):

    import tdrl
    result = tdrl.train("q_iteration", env="tdrl/GridWorld-v0")
    metrics = tdrl.evaluate(result.run_dir, episodes=10)
"""

from __future__ import annotations

__version__ = "0.1.0"

from tdrl import envs as envs  # registers tdrl/GridWorld-v0 and tdrl/PandaGrasp-v0
from tdrl.api import TrainResult, evaluate, load, resolve_config, train
from tdrl.errors import CheckpointError, ConfigError, UserError

__all__ = ["CheckpointError", "ConfigError", "TrainResult", "UserError", "__version__",
           "evaluate", "load", "resolve_config", "train"]
