"""Configs: strict presets, typed values, validation messages, CLI flags from fields."""

from __future__ import annotations

from pathlib import Path

import pytest

from tdrl.algos.tabular import QLearningConfig
from tdrl.api import resolve_config
from tdrl.config import field_docs, from_dict
from tdrl.errors import ConfigError
from tdrl.registry import ALGOS

SHARED = ("env", "env_kwargs", "seed", "total_steps", "device", "num_envs", "eval_episodes",
          "log_every", "checkpoint_every", "threads")


def test_every_available_algorithm_has_the_shared_fields_and_docs():
    for spec in ALGOS.values():
        if not spec.available():
            continue
        cls = spec.config_cls()
        docs = field_docs(cls)
        names = [f for f in cls.__dataclass_fields__]
        for name in SHARED:
            assert name in names, (spec.name, name)
        assert all(docs.get(n) for n in names), (spec.name, [n for n in names if not docs.get(n)])
        cls()  # defaults are valid


def test_unknown_preset_key_fails_with_suggestion(tmp_path: Path):
    preset = tmp_path / "p.yaml"
    preset.write_text("gama: 0.5\n")
    with pytest.raises(ConfigError, match=r"unknown key 'gama'.*did you mean 'gamma'"):
        resolve_config("q_learning", config=preset)


def test_float_for_int_is_refused():
    with pytest.raises(ConfigError, match="total_steps must be an integer"):
        from_dict(QLearningConfig, {"total_steps": 5e3})
    with pytest.raises(ConfigError, match="total_steps must be an integer"):
        from_dict(QLearningConfig, {"total_steps": "5e3"})  # YAML reads 5e3 as a string


def test_out_of_range_values_name_the_field():
    with pytest.raises(ConfigError, match="gamma must be in"):
        QLearningConfig(gamma=1.5)
    with pytest.raises(ConfigError, match="lr_schedule must be one of"):
        from_dict(QLearningConfig, {"lr_schedule": "cosine"})
    with pytest.raises(ConfigError, match="num-envs 1"):
        QLearningConfig(num_envs=4)


def test_precedence_defaults_then_preset_then_flags(tmp_path: Path):
    preset = tmp_path / "p.yaml"
    preset.write_text("algo: q_learning\ngamma: 0.5\nlr: 0.25\n")
    cfg = resolve_config("q_learning", config=preset, lr=0.125)
    assert (cfg.gamma, cfg.lr, cfg.total_steps) == (0.5, 0.125, QLearningConfig().total_steps)


def test_preset_for_another_algorithm_is_refused(tmp_path: Path):
    preset = tmp_path / "p.yaml"
    preset.write_text("algo: q_iteration\n")
    with pytest.raises(ConfigError.__bases__[0], match="is for 'q_iteration'"):
        resolve_config("q_learning", config=preset)


def test_automatic_preset_is_found_for_the_env():
    notes: list[str] = []
    cfg = resolve_config("q_learning", env="FrozenLake-v1", notes=notes)
    assert notes and "configs/q_learning/FrozenLake-v1.yaml" in notes[0]
    assert cfg.lr_schedule == "visits"


def test_exponent_without_a_dot_is_a_float():
    # YAML 1.1 (PyYAML) reads 1e-4 as a string; a float field takes it as the number it is
    assert from_dict(QLearningConfig, {"lr": "1e-4"}).lr == 1e-4
    with pytest.raises(ConfigError, match="lr must be a number"):
        from_dict(QLearningConfig, {"lr": "fast"})
