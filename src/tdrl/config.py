"""Typed configs: shared fields, strict YAML presets, and a CLI generated from the dataclass.

Every algorithm has one frozen dataclass `Config` whose fields carry a docstring each (the
string literal right below the field, as in Python's attribute-docstring convention). This
module turns such a dataclass into `--field-name` flags with that doc and the effective default,
loads YAML presets strictly (an unknown key is an error, never ignored), and checks types
(`total_steps: 5e3` is refused: a float is not an int).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import functools
import inspect
import itertools
import textwrap
import types
import typing
from pathlib import Path
from typing import Any, Literal, Protocol, TypeVar, get_args, get_origin

import yaml

from tdrl.errors import ConfigError
from tdrl.utils import did_you_mean

C = TypeVar("C")

DEVICES = ("auto", "cpu", "cuda")


class RunSettings(Protocol):
    """The fields every algorithm's Config has (the interface contract of the foundation)."""

    env: str
    seed: int
    total_steps: int
    device: str
    num_envs: int
    eval_episodes: int
    log_every: int
    checkpoint_every: int
    threads: int
    env_kwargs: dict[str, Any]


def check_run_settings(cfg: RunSettings) -> None:
    """Validate the shared fields; every Config calls this from `__post_init__`."""
    if not isinstance(cfg.env, str) or not cfg.env:
        raise ConfigError("env must be a non-empty Gymnasium id, e.g. --env CartPole-v1")
    for name in ("total_steps", "log_every", "checkpoint_every", "num_envs"):
        if getattr(cfg, name) < 1 and not (name == "checkpoint_every" and cfg.checkpoint_every == 0):
            raise ConfigError(f"{name} must be >= 1, got {getattr(cfg, name)}; pass --{flag(name)} N")
    if cfg.eval_episodes < 0:
        raise ConfigError(f"eval_episodes must be >= 0, got {cfg.eval_episodes}")
    if cfg.seed < 0:
        raise ConfigError(f"seed must be >= 0, got {cfg.seed}")
    if cfg.device not in DEVICES and not cfg.device.startswith("cuda:"):
        raise ConfigError(f"device must be one of {', '.join(DEVICES)}, got '{cfg.device}'")
    if cfg.threads < 0:
        raise ConfigError(f"threads must be >= 0 (0 keeps torch's default), got {cfg.threads}")


def flag(name: str) -> str:
    return name.replace("_", "-")


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings of a dataclass (and its bases), keyed by field name."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            source = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):
            continue
        body = ast.parse(source).body[0].body  # type: ignore[attr-defined]
        for node, nxt in itertools.pairwise(body):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr)
                and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)
            ):
                docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def field_types(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def coerce(name: str, value: Any, hint: Any) -> Any:
    """Check (and gently convert) one value against its field's type, or raise ConfigError."""
    origin, args = get_origin(hint), get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return coerce(name, value, arg)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(errors[0])
    if origin is Literal:
        if value not in args:
            raise ConfigError(
                f"{name} must be one of {', '.join(map(str, args))}, got '{value}'"
                + did_you_mean(str(value), map(str, args))
            )
        return value
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"{name} must be true or false, got {value!r}")
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                raise ConfigError(f"{name} must be an integer, got {value!r}; write {int(value)}")
            raise ConfigError(f"{name} must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, str):  # YAML 1.1 reads 1e-4 (no dot) as a string
            try:
                return float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{name} must be a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name} must be a string, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{name} must be a list, got {value!r}")
        item = args[0]
        return tuple(coerce(name, v, item) for v in value)
    if origin is dict or hint is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{name} must be a mapping, got {value!r}")
        return dict(value)
    return value


def from_dict(cls: type[C], values: dict[str, Any], source: str = "config") -> C:
    """Build a Config from a mapping; unknown keys and wrong types fail with a clear message."""
    types_ = field_types(cls)
    unknown = [k for k in values if k not in types_]
    if unknown:
        key = unknown[0]
        raise ConfigError(
            f"unknown key '{key}' in {source}{did_you_mean(key, types_)}; "
            f"valid keys are listed by `tdrl train ALGO --help`"
        )
    kwargs = {k: coerce(k, v, types_[k]) for k, v in values.items()}
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as e:
        raise ConfigError(f"invalid {source}: {e}") from e


def to_dict(cfg: Any) -> dict[str, Any]:
    """Plain YAML-able data (tuples become lists)."""
    out = {}
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


def load_yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError(f"config file '{path}' does not exist; check the path")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        first = str(e).splitlines()[0]
        raise ConfigError(f"config file '{path}' is not valid YAML ({first}); fix its syntax") from e
    if not isinstance(data, dict):
        raise ConfigError(f"config file '{path}' must hold a mapping of field: value")
    return data


def save_yaml(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(yaml.safe_dump(data, sort_keys=False))
    tmp.replace(path)


def _parse_cli_value(text: str) -> Any:
    """CLI values are YAML scalars, so `--gamma 0.9`, `--double true`, `--hidden 64,64` work."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def cli_converter(name: str, hint: Any):
    def convert(text: str) -> Any:
        origin = get_origin(hint)
        inner = [a for a in get_args(hint) if a is not type(None)]
        target = inner[0] if origin in (typing.Union, types.UnionType) and len(inner) == 1 else hint
        if get_origin(target) is tuple:
            value: Any = [_parse_cli_value(t) for t in text.replace(",", " ").split()]
        elif get_origin(target) is dict or target is dict:
            # each value is YAML/JSON, so a list or mapping can be one value: goal=[3,6];
            # commas inside brackets or quotes belong to the value, not between pairs
            value = {}
            pairs, depth, quote, start = [], 0, "", 0
            for i, ch in enumerate(text + ","):
                if quote:
                    quote = "" if ch == quote else quote
                elif ch in "'\"":
                    quote = ch
                elif ch in "[{":
                    depth += 1
                elif ch in "]}":
                    depth -= 1
                elif ch == "," and depth <= 0:
                    pairs.append(text[start:i])
                    start = i + 1
            for pair in filter(str.strip, pairs):
                if "=" not in pair:
                    raise argparse.ArgumentTypeError(
                        f"--{flag(name)} takes key=value[,key=value] with YAML/JSON values "
                        f"(e.g. goal=[3,6]); got '{pair}'")
                key, raw = pair.split("=", 1)
                value[key.strip()] = _parse_cli_value(raw)
        elif target is str or get_origin(target) is Literal:
            value = text if text.lower() not in ("null", "none") else None
        else:
            value = _parse_cli_value(text)
        try:
            return coerce(name, value, hint)
        except ConfigError as e:
            raise argparse.ArgumentTypeError(str(e)) from e

    convert.__name__ = name  # argparse uses it in "invalid <name> value" messages
    return convert


def add_config_arguments(parser: argparse.ArgumentParser, cls: type, defaults: dict[str, Any]):
    """One `--field-name VALUE` flag per Config field; help shows the doc and effective default."""
    docs = field_docs(cls)
    for name, hint in field_types(cls).items():
        default = defaults.get(name)
        shown = ",".join(map(str, default)) if isinstance(default, (list, tuple)) else default
        choices = get_args(hint) if get_origin(hint) is Literal else None
        metavar = "{" + ",".join(map(str, choices)) + "}" if choices else _metavar(hint)
        parser.add_argument(
            f"--{flag(name)}",
            dest=name,
            type=cli_converter(name, hint),
            metavar=metavar,
            default=argparse.SUPPRESS,
            help=f"{docs.get(name, '')} (default: {shown})".replace("%", "%%"),
        )


def _metavar(hint: Any) -> str:
    if get_origin(hint) is tuple:
        return "A,B,..."
    if get_origin(hint) is dict or hint is dict:
        return "K=V,..."
    names = {int: "INT", float: "FLOAT", str: "STR", bool: "BOOL"}
    inner = [a for a in get_args(hint) if a is not type(None)] or [hint]
    return names.get(inner[0], "VALUE")
