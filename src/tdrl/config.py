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
import copy
import dataclasses
import functools
import inspect
import itertools
import textwrap
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

import yaml

from tdrl.errors import ConfigError
from tdrl.utils import PRECISIONS, did_you_mean

C = TypeVar("C")

DEVICES = ("auto", "cpu", "cuda")


@dataclass(frozen=True)
class RunConfig:
    """The fields every run has, declared once; each algorithm's Config extends it.

    An algorithm sets its own defaults for these with `run_defaults` rather than declaring them
    again, so the docstrings (and `--help`) stay in one place.
    """

    env: str = "CartPole-v1"
    """Gymnasium id (`module:EnvId` imports the module that registers it)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Keyword arguments for gymnasium.make, e.g. slip=0.2 or is_slippery=false."""
    seed: int = 0
    """Seed of networks, exploration, replay sampling and episode resets."""
    total_steps: int = 100_000
    """Environment steps to learn from (all envs together; DP: Bellman sweeps)."""
    eval_episodes: int = 10
    """Deterministic-policy episodes at each evaluation (0: none)."""
    eval_every: int = 0
    """Evaluate every this many steps (0: only at the end)."""
    log_every: int = 1_000
    """Log metrics every this many steps."""
    checkpoint_every: int | None = None
    """Checkpoint every this many steps (null: every tenth of total_steps, so a crash loses at
    most a tenth of the run; 0: only at the end)."""

    def __post_init__(self) -> None:
        if not isinstance(self.env, str) or not self.env:
            raise ConfigError("env must be a non-empty Gymnasium id, e.g. --env CartPole-v1")
        for name in ("total_steps", "log_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}; "
                                  f"pass --{flag(name)} N")
        for name in ("eval_episodes", "eval_every", "checkpoint_every", "seed"):
            if (getattr(self, name) or 0) < 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)}; "
                                  f"pass --{flag(name)} 0 or more")


    @property
    def checkpoint_interval(self) -> int:
        """checkpoint_every, with null resolved to a tenth of total_steps."""
        if self.checkpoint_every is None:
            return max(self.total_steps // 10, 1)
        return self.checkpoint_every


@dataclass(frozen=True)
class TorchRunConfig(RunConfig):
    """RunConfig plus what a run with torch networks and vector envs needs."""

    device: str = "cpu"
    """Torch device: cpu, cuda, cuda:N or auto (CUDA when present; small MLPs are often
    fastest on the CPU)."""
    threads: int = 1
    """Torch intra-op threads (0 keeps torch's default)."""
    num_envs: int = 1
    """Parallel envs collecting experience (1 keeps checkpoint resume exact)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.device not in DEVICES and not self.device.startswith("cuda:"):
            raise ConfigError(f"device must be one of {', '.join(DEVICES)}, got '{self.device}'")
        if self.threads < 0:
            raise ConfigError(f"threads must be >= 0 (0 keeps torch's default), got {self.threads}")
        if self.num_envs < 1:
            raise ConfigError(f"num_envs must be >= 1, got {self.num_envs}; pass --num-envs 1")


@dataclass(frozen=True)
class OffPolicyConfig(TorchRunConfig):
    """The fields of the off-policy loop (DQN, DDPG, TD3, SAC): a replay buffer D and when to
    learn from it."""

    gamma: float = 0.99
    """Discount factor γ."""
    buffer_size: int = 1_000_000
    """Capacity of the replay buffer D (oldest transitions are overwritten)."""
    batch_size: int = 256
    """|B|: transitions per gradient step."""
    learning_starts: int = 5_000
    """Uniform random actions and no updates for the first this many env steps."""
    save_best: bool = True
    """Keep checkpoints/best.pt: the policy of the best evaluation so far;
    `tdrl eval RUN --checkpoint RUN/checkpoints/best.pt` evaluates it."""
    save_buffer: bool = True
    """Put the replay buffer into checkpoints (exact resume; large for Atari)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 <= self.gamma <= 1.0:
            raise ConfigError(f"gamma must be in [0, 1], got {self.gamma}; pass --gamma 0.99")
        for name in ("batch_size", "buffer_size"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)}; "
                                  f"pass --{flag(name)} 1 or more")
        if self.buffer_size < self.batch_size:
            raise ConfigError(f"buffer_size ({self.buffer_size}) must be >= batch_size "
                              f"({self.batch_size}); raise --buffer-size")
        if self.learning_starts < 0:
            raise ConfigError(f"learning_starts must be >= 0, got {self.learning_starts}")


@dataclass(frozen=True)
class ActorCriticConfig(OffPolicyConfig):
    """What DDPG, TD3 and SAC share on top of the off-policy loop: an actor, Q-functions with
    Polyak-averaged targets, and the update-to-data schedule."""

    rho: float = 0.995
    """Polyak factor ρ: φ_targ ← ρ φ_targ + (1 − ρ) φ (τ = 1 − ρ = 0.005)."""
    actor_lr: float = 3e-4
    """Adam step size for the policy."""
    critic_lr: float = 3e-4
    """Adam step size for the Q-function(s)."""
    actor_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of the actor."""
    critic_hidden: tuple[int, ...] = (256, 256)
    """Hidden layer widths of each Q-function (input: concatenated s and a)."""
    update_every: int = 1
    """Env steps between bursts of updates ("if it's time to update")."""
    utd_ratio: float = 1.0
    """Update-to-data ratio: gradient steps per env step."""
    compile: bool = False
    """torch.compile the loss computations (pays compile time once; helps mostly on GPU)."""
    precision: str = "auto"
    """Matrix products of the updates: fp32, bf16 (oneDNN rounds their inputs to bfloat16,
    float32 everywhere else; ~1.5x faster updates with AMX) or auto (bf16 on a CPU with AMX)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 <= self.rho < 1.0:
            raise ConfigError(f"rho must be in [0, 1) (φ_targ ← ρ φ_targ + (1−ρ) φ), got "
                              f"{self.rho}; pass --rho 0.995")
        if self.update_every < 1:
            raise ConfigError(f"update_every must be >= 1, got {self.update_every}")
        if not self.utd_ratio > 0:
            raise ConfigError(f"utd_ratio must be > 0 (gradient steps per env step), got "
                              f"{self.utd_ratio}; pass --utd-ratio 1")
        for name in ("actor_lr", "critic_lr"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("actor_hidden", "critic_hidden"):
            sizes = getattr(self, name)
            if not sizes or min(sizes) < 1:
                raise ConfigError(f"{name} must list positive layer widths, got {sizes}; "
                                  f"pass --{flag(name)} 256,256")
        if self.precision not in PRECISIONS:
            raise ConfigError(f"precision must be one of {', '.join(PRECISIONS)}, got "
                              f"'{self.precision}'; pass --precision auto")


@dataclass(frozen=True)
class OnPolicyConfig(TorchRunConfig):
    """The fields of the on-policy loop (VPG, PPO): rollouts, return estimation, the policy and
    value networks."""

    n_steps: int = 2048
    """Rollout length per sub-env per update (complete-episode estimators run on to each
    episode end)."""
    gamma: float = 0.99
    """Discount γ (1.0 gives the lecture's undiscounted R(τ) and reward-to-go)."""
    gae_lambda: float = 0.95
    """λ of GAE (1.0: Monte-Carlo advantages R̂_t − V(s_t))."""
    normalize_advantage: bool = True
    """Standardise advantages (a constant shift/scale per batch; reduces variance)."""
    normalize_obs: bool = False
    """Standardise observations with running statistics (stored in checkpoints)."""
    normalize_reward: bool = False
    """Divide rewards by the running std of the discounted return."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the (separate) policy and value networks."""
    activation: Literal["tanh", "relu"] = "tanh"
    """Hidden activation."""
    ortho_init: bool = True
    """Orthogonal initialisation (policy head gain 0.01: a near-uniform first policy; value
    head 1)."""
    log_std_init: float = 0.0
    """Initial log σ of the Gaussian policy (Box actions)."""
    max_grad_norm: float | None = 0.5
    """Clip the policy gradient's global norm to this (null: no clipping)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.device.startswith("cuda"):
            raise ConfigError("vpg/ppo run on the CPU (per-step inference on small MLPs); "
                              "use --device cpu")
        if not 0.0 <= self.gamma <= 1.0 or not 0.0 <= self.gae_lambda <= 1.0:
            raise ConfigError("gamma and gae_lambda must be in [0, 1]; e.g. --gamma 0.99")
        if self.n_steps < 1:
            raise ConfigError(f"n_steps must be >= 1, got {self.n_steps}; e.g. --n-steps 2048")
        if self.max_grad_norm is not None and self.max_grad_norm <= 0:
            raise ConfigError("max_grad_norm must be > 0 or null (no clipping)")
        if not self.hidden or min(self.hidden) < 1:
            raise ConfigError(f"hidden must list positive layer widths, got {self.hidden}; "
                              f"pass --hidden 64,64")


def run_defaults(**defaults: Any) -> Callable[[type[C]], type[C]]:
    """Class decorator (under `@dataclass`): this algorithm's defaults for inherited fields.

        @dataclass(frozen=True)
        @run_defaults(env="Pendulum-v1", total_steps=100_000)
        class Config(TorchRunConfig): ...

    The field keeps its type, its docstring and its place in `--help`; only the default moves.
    Mutable defaults (dicts, lists) get a fresh copy per instance.
    """

    def decorate(cls: type[C]) -> type[C]:
        hints = {}
        for base in cls.__mro__[1:]:
            if dataclasses.is_dataclass(base):
                hints = {**typing.get_type_hints(base), **hints}
        annotations = dict(inspect.get_annotations(cls))
        own = dict(annotations)
        for name, value in defaults.items():
            if name not in hints:
                raise TypeError(f"run_defaults: {cls.__name__} inherits no field '{name}'")
            own[name] = hints[name]
            if isinstance(value, (dict, list, set)):
                setattr(cls, name, field(default_factory=functools.partial(copy.deepcopy, value)))
            else:
                setattr(cls, name, value)
        # inherited fields first, in the base's order, then the class's own (dataclass keeps a
        # redeclared field at its base position anyway; this keeps __annotations__ tidy)
        cls.__annotations__ = {**{k: own[k] for k in defaults}, **annotations}
        return cls

    return decorate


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
        if not -(2**63) <= value < 2**63:  # numpy, torch and TensorBoard steps are 64-bit
            raise ConfigError(f"{name} must be below 2**63 (a 64-bit integer), got {value}")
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
    if not isinstance(values, dict):
        raise ConfigError(f"{source} must hold a mapping of field: value, got {values!r:.80}")
    odd = [k for k in values if not isinstance(k, str)]
    if odd:  # YAML reads `?`, `1:` or `[a]:` as a key that is no name
        raise ConfigError(f"{source} has the key {odd[0]!r:.40}, which is not a field name; "
                          f"keys are names like gamma or total_steps")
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
        data = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
    except yaml.YAMLError as e:
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise ConfigError(f"config file '{path}' is not valid YAML ({first}); fix its syntax") from e
    except (OSError, UnicodeDecodeError, RecursionError) as e:  # unreadable, binary, too deep
        raise ConfigError(f"config file '{path}' cannot be read as YAML text "
                          f"({type(e).__name__}); pass a UTF-8 YAML file of field: value") from e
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
