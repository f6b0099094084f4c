"""Configs: strict presets, typed values, validation messages, CLI flags from fields."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from tdrl.algos.tabular import QLearningConfig
from tdrl.api import resolve_config
from tdrl.config import RunConfig, TorchRunConfig, field_docs, from_dict
from tdrl.errors import ConfigError
from tdrl.registry import ALGOS


def test_every_available_algorithm_has_the_shared_fields_and_docs():
    shared = [f.name for f in dataclasses.fields(RunConfig)]
    for spec in ALGOS.values():
        if not spec.available():
            continue
        cls = spec.config_cls()
        assert issubclass(cls, RunConfig), spec.name
        # deep algorithms get device / threads / num_envs; tabular ones do not carry them unused
        assert issubclass(cls, TorchRunConfig) == (spec.name not in ("q_iteration", "q_learning"))
        docs = field_docs(cls)
        names = [f for f in cls.__dataclass_fields__]
        assert names[:len(shared)] == shared, spec.name  # shared fields first, in one order
        assert all(docs.get(n) for n in names), (spec.name, [n for n in names if not docs.get(n)])
        cls()  # defaults are valid


def test_shared_fields_are_declared_once():
    """`total_steps: int` appears in one source file: an algorithm sets its own default with
    run_defaults instead of declaring the field again."""
    src = Path(__file__).resolve().parents[1] / "src" / "tdrl"
    declaring = [p for p in src.rglob("*.py") if "    total_steps: int" in p.read_text()]
    assert [p.name for p in declaring] == ["config.py"]


def test_run_defaults_moves_only_the_default():
    from tdrl.algos import sac, td3

    assert td3.Config().learning_starts == 25_000 and sac.Config().learning_starts == 5_000
    from tdrl.config import OffPolicyConfig

    # the docstring stays the layer's own
    assert field_docs(td3.Config)["learning_starts"] == field_docs(OffPolicyConfig)["learning_starts"]
    a, b = td3.Config(), td3.Config()
    assert a.env_kwargs is not b.env_kwargs  # mutable defaults are fresh per instance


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
    with pytest.raises(ConfigError, match="unknown key 'num_envs'"):
        from_dict(QLearningConfig, {"num_envs": 4})  # tabular methods step one env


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
