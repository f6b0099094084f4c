"""Fuzzing the CLI and the config loader: whatever flags, values, types and YAML a user types,
tdrl answers with exit code 0 or 2 (a one-line error), never a traceback.

Training itself is stubbed (the algorithm's train function returns at once), so every other
layer runs for real: argument parsing, presets, config coercion and validation, env ids, the run
dir, its lock and its logger. `TDRL_FUZZ_EXAMPLES` raises the number of cases per test.
"""

from __future__ import annotations

import contextlib
import io
import os
import types
import typing
from pathlib import Path
from typing import Any
from unittest import mock

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, event, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from tdrl.cli import main  # noqa: E402
from tdrl.config import field_types, flag, from_dict, load_yaml  # noqa: E402
from tdrl.errors import UserError  # noqa: E402
from tdrl.registry import ALGOS, AlgoSpec  # noqa: E402

EXAMPLES = int(os.environ.get("TDRL_FUZZ_EXAMPLES", "60"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow, HealthCheck.data_too_large])


def _fields(name: str) -> dict[str, Any] | None:
    try:
        return field_types(ALGOS[name].config_cls())
    except UserError:  # an algorithm whose extra is not installed
        return None


FIELDS = {name: f for name in sorted(ALGOS) if (f := _fields(name)) is not None}
ALGO_NAMES = sorted(FIELDS)
ENVS = ["CartPole-v1", "Pendulum-v1", "FrozenLake-v1", "tdrl/GridWorld-v0", "MountainCar-v0",
        "CartPol-v1", "", "ALE/Pong-v5", "no/such-v0"]
TOKENS = ["null", "~", "none", "true", "false", "yes", "0", "-1", "1", "2", "3", "1e3", "5e3",
          "0.5", "-0.0", "nan", ".nan", "inf", "-inf", ".inf", "0x10", "1_000", "[", "]", "{",
          "}", "[1,2]", "{a: 1}", "a=1", "a=", "=1", "a=b=c", "k=[1,2]", "k={x: [}", "1,2,3",
          "64,64", ",", "' '", '"', "!!python/object:os.system", "&a", "*a", "%", "--", "-",
          "🙂", "\x00", "9" * 25, "-" + "9" * 25, "1" * 400, "auto", "cpu", "cuda", "cuda:0",
          "cuda:x", "fp32", "bf16", "tanh", "relu", "cosine", "linear", "map_name=9x9",
          "is_slippery=maybe", "slip=2", "goal=[99,99]", "max_episode_steps=-1"]

# stray words argparse must reject or take: other flags, options of the base parser
EXTRA_ARGS = ["--help", "-h", "--quiet", "--no-preset", "--config", "--run-dir", "--resume",
              "--checkpoint", "--total", "--env=", "--env=CartPole-v1", "--gama", "-x", "x"]

WORDS = [*EXTRA_ARGS, "train", "eval", "plot", "list", "export", "--episodes", "--seed",
         "--device", "--env-kwargs", "--json", "--format", "--out"]

values = st.one_of(
    st.sampled_from(TOKENS),
    st.integers(min_value=-(2**70), max_value=2**70).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.text(min_size=0, max_size=12),
    st.lists(st.sampled_from([*TOKENS, "8", "16"]), min_size=1, max_size=3).map(",".join),
)


def plausible(hint: Any) -> st.SearchStrategy[str]:
    """Values of the field's own type, mostly in range, so cases get past validation too."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    inner = [a for a in args if a is not type(None)]
    if origin in (typing.Union, types.UnionType) and len(inner) == 1:
        return plausible(inner[0]) | st.just("null")
    if origin is typing.Literal:
        return st.sampled_from([str(a) for a in args])
    if hint is bool:
        return st.sampled_from(["true", "false"])
    if hint is int:
        return st.integers(0, 64).map(str)
    if hint is float:
        return st.floats(0.0, 1.0).map(lambda x: f"{x:.3g}")
    if origin is tuple:
        return st.lists(st.integers(1, 16), min_size=1, max_size=2).map(
            lambda xs: ",".join(map(str, xs)))
    if origin is dict or hint is dict:
        return st.sampled_from(["", "slip=0.1", "random_start=true", "is_slippery=false",
                                "map_name=4x4", "goal=[2,5]", "max_episode_steps=20"])
    return st.sampled_from([*ENVS, "auto", "cpu"])


def _stub_training(cfg: Any, run: Any) -> dict[str, Any]:
    return {"steps": 0}


@contextlib.contextmanager
def stubbed_training():
    with mock.patch.object(AlgoSpec, "train_fn", lambda self: _stub_training):
        yield


def run_main(argv: list[str]) -> tuple[int, str]:
    """Exit code and stderr of `tdrl ARGV`; any exception but SystemExit(0|2) fails the test."""
    err = io.StringIO()
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as e:  # argparse's own --help on the subcommands
            code = e.code if isinstance(e.code, int) else 2
    return code, err.getvalue()


def _outside(word: str) -> bool:
    """A word that could name a place outside the test's folder ('/x', '~', '../x', '--x=/y'):
    the fuzz runs as whoever runs the tests, perhaps root, so such cases are never run."""
    return any(part.startswith(("/", "~")) or ".." in part for part in (word, word.split("=", 1)[-1]))


def check(argv: list[str], trusted: frozenset[str] = frozenset()) -> None:
    """`trusted`: the paths the test itself made (outside the current folder)."""
    hypothesis.assume(not any(_outside(word) for word in argv if word not in trusted))
    code, err = run_main(argv)
    event(f"exit {code}")  # pytest --hypothesis-show-statistics: how many got past validation
    assert code in (0, 2), (argv, code, err)
    assert "Traceback" not in err, (argv, err)
    if code == 2:  # one line: tdrl: error: ..., perhaps after warnings
        errors = [line for line in err.splitlines() if line.startswith("tdrl: error: ")]
        assert len(errors) == 1, (argv, err)


@st.composite
def train_argv(draw: st.DrawFn) -> list[str]:
    algo = draw(st.sampled_from(ALGO_NAMES))
    names = sorted(FIELDS[algo])
    argv = ["train", algo]
    for name in draw(st.lists(st.sampled_from(names), max_size=4, unique=True)):
        hint = FIELDS[algo][name]
        value = draw(st.sampled_from(ENVS)) if name == "env" and draw(st.booleans()) \
            else draw(plausible(hint) if draw(st.booleans()) else values)
        if draw(st.booleans()):
            argv += [f"--{flag(name)}", value]
        else:
            argv.append(f"--{flag(name)}={value}")
    if draw(st.integers(0, 3)) == 0:
        argv.insert(draw(st.integers(2, len(argv))), draw(st.sampled_from(EXTRA_ARGS)))
    if draw(st.booleans()):
        argv.append("--quiet")
    return argv


@FUZZ
@given(argv=train_argv())
def test_train_flags_exit_0_or_2(argv: list[str]) -> None:
    with stubbed_training():
        check(argv)


@st.composite
def tabular_argv(draw: st.DrawFn) -> list[str]:
    """Tabular runs that really train (a few hundred steps on the grid world or FrozenLake):
    env kwargs and step sizes reach the env and the math, not only the config."""
    algo = draw(st.sampled_from([a for a in ("q_iteration", "q_learning") if a in FIELDS]))
    env = draw(st.sampled_from(["tdrl/GridWorld-v0", "FrozenLake-v1"]))
    argv = ["train", algo, "--env", env, "--total-steps", str(draw(st.integers(1, 300))),
            "--quiet", "--eval-episodes", str(draw(st.integers(0, 2)))]
    names = sorted(set(FIELDS[algo]) - {"env", "total_steps", "eval_episodes"})
    for name in draw(st.lists(st.sampled_from(names), max_size=3, unique=True)):
        hint = FIELDS[algo][name]
        argv += [f"--{flag(name)}", draw(plausible(hint) if draw(st.integers(0, 3)) else values)]
    return argv


@settings(FUZZ, max_examples=max(EXAMPLES // 4, 5))
@given(argv=tabular_argv())
def test_tabular_training_exit_0_or_2(argv: list[str]) -> None:
    check(argv)


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory) -> Path:
    run_dir = Path(tmp_path_factory.mktemp("fuzz")) / "q"
    code, err = run_main(["train", "q_iteration", "--run-dir", str(run_dir), "--quiet"])
    assert code == 0, err
    return run_dir


EVAL_FLAGS = {
    "--episodes": st.sampled_from(["-1", "0", "1", "3", "x", "1.5", "", "nan", "1e3"]),
    "--seed": st.integers(0, 100).map(str) | st.integers(-3, 2**64).map(str) | values.filter(
        lambda v: not v.lstrip("-").isdigit() or len(v) > 18),
    "--device": st.sampled_from(["auto", "cpu", "cuda", "cuda:0", "cuda:x", "tpu", "", "CPU"]),
    "--env-kwargs": plausible(dict) | values,
    "--split": values,
    "--objects": values,
    "--checkpoint": st.sampled_from(["", "nope.pt", "config.yaml", "metrics.csv", "."]),
}


@settings(FUZZ, max_examples=EXAMPLES * 2)  # cheap: most cases stop at a flag
@given(flags=st.lists(st.sampled_from(sorted(EVAL_FLAGS)), max_size=3, unique=True),
       data=st.data(), json_out=st.booleans())
def test_eval_flags_exit_0_or_2(trained_run: Path, flags: list[str], data: st.DataObject,
                                json_out: bool) -> None:
    argv, trusted = ["eval", str(trained_run)], {str(trained_run)}
    for name in flags:
        value = data.draw(EVAL_FLAGS[name])
        if name == "--checkpoint" and value not in ("", "nope.pt"):
            value = str(trained_run / value)
            trusted.add(value)
        argv += [name, value]
    check([*argv, "--json"] if json_out else argv, frozenset(trusted))


@FUZZ
@given(argv=st.lists(st.one_of(st.sampled_from(WORDS), values), min_size=1, max_size=5))
def test_any_words_exit_0_or_2(argv: list[str]) -> None:
    if argv[0] in ("sweep", "report", "grasp"):  # their own test files fuzz nothing; skip
        return
    with stubbed_training():
        check(argv)


yaml_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(min_value=-(2**70), max_value=2**70),
              st.floats(), st.text(max_size=8)),
    lambda children: st.lists(children, max_size=3)
    | st.dictionaries(st.text(max_size=6), children, max_size=3),
    max_leaves=6,
)


@st.composite
def config_dicts(draw: st.DrawFn) -> tuple[str, dict[str, Any]]:
    algo = draw(st.sampled_from(ALGO_NAMES))
    keys = st.sampled_from(sorted(FIELDS[algo])) | st.text(max_size=8)
    return algo, draw(st.dictionaries(keys, yaml_values, max_size=5))


@FUZZ
@given(case=config_dicts())
def test_from_dict_raises_only_config_errors(case: tuple[str, dict[str, Any]]) -> None:
    algo, values_ = case
    with contextlib.suppress(UserError):
        from_dict(ALGOS[algo].config_cls(), values_, source="fuzz")


yaml_texts = st.one_of(
    st.text(max_size=80),
    st.lists(st.sampled_from(["gamma: 0.9", "total_steps: 5e3", "seed: [1]", "env: {a: 1}",
                              "- 1", "a: b: c", ": x", "env_kwargs: {slip: .nan}", "&a x: *a",
                              "!!python/object/apply:os.system ['true']", "\t", "'", "{",
                              "hidden: 64,64", "algo: dqn", "algo: [1]", "lr: !!binary AA==",
                              "? [a, b]\n: 1", "x: 2001-01-01", "gamma: 1_0"]),
             max_size=4).map("\n".join),
)


@FUZZ
@given(algo=st.sampled_from(ALGO_NAMES), text=yaml_texts)
def test_yaml_presets_exit_0_or_2(algo: str, text: str, tmp_path_factory) -> None:
    path = Path(tmp_path_factory.mktemp("preset")) / "preset.yaml"
    try:
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
    except (UnicodeEncodeError, ValueError):
        return  # not a file anyone can write
    with contextlib.suppress(UserError):
        data = load_yaml(path)
        data.pop("algo", None)
        from_dict(ALGOS[algo].config_cls(), data, source=str(path))
    with stubbed_training():
        check(["train", algo, "--config", str(path), "--quiet"], frozenset({str(path)}))
