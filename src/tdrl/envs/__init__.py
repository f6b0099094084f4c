"""tdrl's own environments and the one place that turns an env string into an env.

Importing `tdrl` registers:
- `tdrl/GridWorld-v0`: the lecture's 12×7 grid world (see `tdrl.envs.gridworld`);
- `tdrl/PandaGrasp-v0`: 6D grasping from point clouds (needs the `grasp` extra: pybullet);
- `tdrl/PointGoal-v0`: a point steered to a goal, with Dict observations (`tdrl.envs.point_goal`).

An env string is a registered Gymnasium id (`CartPole-v1`), `module:EnvId-v0` (import the
module, which registers the id, then make it) or `module:ClassName` (a `gymnasium.Env` subclass
that is not registered). The string is stored in a run's config.yaml, so `tdrl eval` and
`--resume` import the same module again.

Trust model: tdrl imports only modules that are already importable from `sys.path` (installed
packages or folders on PYTHONPATH, i.e. code the user chose to trust) and follows a recorded
entry point only to a `gymnasium.Env` subclass or a registered id, so a run directory someone
hands over names code but cannot supply or call any other code.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import re
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import gymnasium as gym
from gymnasium.envs.registration import EnvSpec

from tdrl.errors import UserError
from tdrl.utils import did_you_mean

GRIDWORLD_ID = "tdrl/GridWorld-v0"
GRASP_ID = "tdrl/PandaGrasp-v0"
POINT_GOAL_ID = "tdrl/PointGoal-v0"
LOCAL_NAMESPACE = "local"
"""Ids that `env_string` registers for envs passed from Python that no module can name."""

# Entry points in these packages come with their ids (nothing for tdrl to record or check).
_KNOWN_PACKAGES = ("gymnasium", "tdrl", "ale_py", "shimmy")
_MODULE_NAME = re.compile(r"[A-Za-z_]\w*(\.[A-Za-z_]\w*)*")
_OWN_ENV_HINT = "your own env: --env your_module:EnvId-v0 (or your_module:ClassName)"


def register_envs() -> None:
    if GRIDWORLD_ID not in gym.registry:
        gym.register(GRIDWORLD_ID, entry_point="tdrl.envs.gridworld:GridWorld",
                     max_episode_steps=200)
    if GRASP_ID not in gym.registry:
        gym.register(GRASP_ID, entry_point="tdrl.envs.grasp.env:PandaGraspEnv")
    if POINT_GOAL_ID not in gym.registry:
        gym.register(POINT_GOAL_ID, entry_point="tdrl.envs.point_goal:PointGoal",
                     max_episode_steps=50)


def import_quietly(module: str) -> None:
    """Import `module` (if installed) with stdout and stderr silenced: pybullet's C code
    prints its build time on import, which would land inside tdrl's own output."""
    if importlib.util.find_spec(module) is None:
        return
    import ctypes
    import os

    sys.stdout.flush()
    sys.stderr.flush()
    saved = {fd: os.dup(fd) for fd in (1, 2)}
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        for fd in saved:
            os.dup2(devnull, fd)
        with contextlib.suppress(ImportError):
            importlib.import_module(module)
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None).fflush(None)  # what C's stdio still buffers goes to /dev/null too
    finally:
        for fd, copy in saved.items():
            os.dup2(copy, fd)
            os.close(copy)
        os.close(devnull)


def tdrl_env_ids() -> list[str]:
    return sorted(k for k in gym.registry if k.startswith("tdrl/"))


def _import_env_plugins(env_id: str) -> None:
    """Registering Atari or MuJoCo ids needs their packages imported first."""
    if env_id.startswith("ALE/"):
        try:
            import ale_py

            gym.register_envs(ale_py)
        except ImportError as e:
            raise UserError(
                f"env '{env_id}' needs the Atari extra; run: pip install 'tdrl[atari]'") from e


# ---- env strings: id, module:id, module:Class -------------------------------------------


def split_env(env: str) -> tuple[str | None, str]:
    """('module', 'EnvId-v0') for 'module:EnvId-v0'; (None, env) for a plain id."""
    module, sep, name = env.partition(":")
    if not sep:
        return None, env
    if not module or not name or ":" in name:
        raise UserError(f"env '{env}' is not ID, module:ID or module:ClassName; "
                        f"e.g. --env my_envs:Corridor-v0")
    return module, name


_DATA_DIRS: set[Path] = set()
"""Run directories this process has read: data, never a place to import env code from."""


def treat_as_data(run_dir: str | Path) -> None:
    """Refuse env modules that lie inside `run_dir` (a run dir someone handed over could carry
    a `my_envs.py` of its own and be evaluated from inside, where '' is on sys.path)."""
    _DATA_DIRS.add(Path(run_dir).resolve())


def _inside_data_dir(module: str) -> Path | None:
    """The run dir that `module`'s top-level package would be imported from, if any; found
    without running code (a top-level spec is only looked up, not executed)."""
    if not _DATA_DIRS:
        return None
    try:
        top = importlib.util.find_spec(module.split(".")[0])
    except (ImportError, ValueError):
        return None
    places = [top.origin, *(top.submodule_search_locations or [])] if top is not None else []
    for place in filter(None, places):
        path = Path(place).resolve()
        for data_dir in _DATA_DIRS:
            if path.is_relative_to(data_dir):
                return data_dir
    return None


def import_env_module(module: str) -> ModuleType:
    """Import an env module that lies on `sys.path`; anything else is refused before it runs."""
    if not _MODULE_NAME.fullmatch(module):
        raise UserError(f"env module '{module}' is not a Python module name; write "
                        f"package.module:EnvId (a module on sys.path, not a file path)")
    if (data_dir := _inside_data_dir(module)) is not None:
        raise UserError(f"env module '{module}' would be imported from the run directory "
                        f"'{data_dir}' itself; tdrl imports env code only from installed packages "
                        f"or PYTHONPATH folders outside run directories")
    try:
        found = importlib.util.find_spec(module)
    except (ImportError, ValueError):  # a parent package is missing
        found = None
    if found is None:
        raise UserError(f"env module '{module}' is not installed; pip install it or put its "
                        f"folder on PYTHONPATH (e.g. PYTHONPATH=. tdrl ...)")
    try:
        return importlib.import_module(module)
    except Exception as e:  # the module's own top-level code failed: say which and how
        raise UserError(f"importing env module '{module}' failed: {type(e).__name__}: "
                        f"{str(e).splitlines()[0] if str(e) else ''}") from e


def _describe(obj: Any) -> str:
    if isinstance(obj, type):
        return f"the class {obj.__module__}.{obj.__qualname__}"
    return f"a {type(obj).__name__}"


def resolve_env(env: str) -> str | EnvSpec:
    """What `gymnasium.make` gets for an env string: a registered id, or a spec whose entry
    point is a `gymnasium.Env` subclass. Nothing else a string names is ever called."""
    module, name = split_env(env)
    if module is None:
        check_env_id(name)
        return name
    mod = import_env_module(module)
    _import_env_plugins(name)
    if name in gym.registry:  # the module registered it on import
        return name
    obj: Any = mod
    for part in name.split("."):
        # a plain attribute walk: no call, no import beyond the module already loaded
        obj = getattr(obj, part, None) if part.isidentifier() else None
        if obj is None:
            raise UserError(f"module '{module}' registers no env id '{name}' and has no "
                            f"gymnasium.Env class of that name{did_you_mean(name, gym.registry)}")
    if not (isinstance(obj, type) and issubclass(obj, gym.Env)):
        raise UserError(f"'{env}' is {_describe(obj)}, not a gymnasium.Env subclass or a "
                        f"registered env id; tdrl only makes envs from those")
    return EnvSpec(id=name, entry_point=obj)


def check_env_id(env: str) -> None:
    """Raise a one-line UserError for an env string that names no env."""
    if ":" in env:
        resolve_env(env)
        return
    _import_env_plugins(env)
    if env not in gym.registry:
        raise UserError(
            f"unknown env id '{env}'{did_you_mean(env, gym.registry)}; `tdrl list` shows "
            f"tdrl's envs, gymnasium.pprint_registry() all of them; {_OWN_ENV_HINT}")


def gym_target(env: str, kwargs: dict[str, Any]) -> tuple[str | EnvSpec, dict[str, Any]]:
    """(id or spec, kwargs) for gymnasium.make / make_vec. An unregistered class has no time
    limit of its own: `max_episode_steps` in its kwargs becomes the spec's."""
    target = resolve_env(env)
    if isinstance(target, EnvSpec) and "max_episode_steps" in kwargs:
        kwargs = dict(kwargs)
        target.max_episode_steps = int(kwargs.pop("max_episode_steps"))
    return target, kwargs


def make_env(env_id: str, render_mode: str | None = None, **kwargs: Any) -> gym.Env:
    """`gymnasium.make` with user-facing errors for unknown ids and missing extras."""
    target, kwargs = gym_target(env_id, kwargs)
    if render_mode is not None:  # an env class of the user's may not take the argument at all
        kwargs = {**kwargs, "render_mode": render_mode}
    try:
        return gym.make(target, **kwargs)
    except ModuleNotFoundError as e:
        extra = {"pybullet": "grasp", "mujoco": "mujoco", "ale_py": "atari"}.get(
            (e.name or "").split(".")[0])
        hint = f"pip install 'tdrl[{extra}]'" if extra else f"pip install {e.name}"
        raise UserError(f"env '{env_id}' needs the missing package '{e.name}'; run: {hint}") from e
    except (gym.error.Error, TypeError, ValueError) as e:
        raise UserError(f"cannot make env '{env_id}' with {kwargs or 'no kwargs'}: {e}") from e
    except KeyError as e:  # an env looking a kwarg's value up in its own table (map_name=9x9)
        raise UserError(bad_kwarg_message(env_id, kwargs, e)) from e


def bad_kwarg_message(env_id: str, kwargs: dict[str, Any], error: KeyError) -> str:
    """One line for a KeyError raised while making an env: the kwarg whose value it names."""
    missing = error.args[0] if error.args else None
    named = [k for k, v in kwargs.items() if k != "render_mode" and _same(v, missing)]
    if named:
        return (f"env '{env_id}' does not know {named[0]}={missing!r}; check --env-kwargs "
                f"{named[0]}=... against the env's documentation")
    return (f"cannot make env '{env_id}' with {kwargs or 'no kwargs'}: KeyError {missing!r}; "
            f"check --env-kwargs against the env's documentation")


def _same(value: Any, key: Any) -> bool:
    try:
        return bool(value == key)
    except Exception:  # an array compared with a key, or the like
        return False


# ---- envs passed from Python, and checking the ones tdrl did not write -------------------


def importable_name(obj: Any) -> str | None:
    """'module:qualname' when a fresh process can import `obj` by that name, else None."""
    module, qualname = getattr(obj, "__module__", None), getattr(obj, "__qualname__", "")
    if not module or module == "__main__" or "<" in qualname:
        return None
    try:
        if importlib.util.find_spec(module) is None:
            return None
    except (ImportError, ValueError):
        return None
    found: Any = sys.modules.get(module)
    for part in qualname.split("."):
        found = getattr(found, part, None)
    return f"{module}:{qualname}" if found is obj else None


def env_string(env: Any, notes: list[str] | None = None) -> str | None:
    """The env string a run records for `tdrl.train(env=...)`: an id, an Env class or a
    function returning an env. A class or function no module can name is registered as
    `local/<name>-v0` for this process, and `notes` says that eval / resume need it again."""
    if env is None or isinstance(env, str):
        return env
    if isinstance(env, gym.Env):
        raise UserError("pass the env's class, a function that makes it, or its id, not an env "
                        "instance: tdrl makes its own copies (per --num-envs and for evaluation)")
    is_class = isinstance(env, type)
    if is_class and not issubclass(env, gym.Env):
        raise UserError(f"env class {env.__qualname__} does not subclass gymnasium.Env")
    if not is_class and not callable(env):
        raise UserError(f"env must be an id, a gymnasium.Env class or a function returning an "
                        f"env; got {type(env).__name__}")
    if is_class and (name := importable_name(env)) is not None:
        return name
    label = re.sub(r"[^\w.-]", "_", getattr(env, "__name__", "env")).strip("_") or "env"
    env_id = f"{LOCAL_NAMESPACE}/{label}-v0"
    spec = gym.registry.get(env_id)
    if spec is None or spec.entry_point is not env:
        gym.registry.pop(env_id, None)  # a new definition of the same name (a notebook rerun)
        gym.register(env_id, entry_point=env)
    if notes is not None:
        what = "a function" if not is_class else "defined in a script, not an importable module"
        notes.append(f"note: the env is {what}, so the run records it as '{env_id}'; tdrl eval "
                     f"and --resume need it registered again (gymnasium.register('{env_id}', "
                     f"entry_point=...)) or an Env class in an importable module")
    return env_id


def registered_outside(env: str) -> bool:
    """True for a plain id whose entry point lives outside Gymnasium, tdrl and ALE."""
    if ":" in env or env not in gym.registry or env.startswith(f"{LOCAL_NAMESPACE}/"):
        return False  # a local id has its own note (env_string)
    entry = gym.registry[env].entry_point
    module = entry.split(":")[0] if isinstance(entry, str) else getattr(entry, "__module__", "")
    return (module or "").split(".")[0] not in _KNOWN_PACKAGES


def is_custom(env: str) -> bool:
    return ":" in env or registered_outside(env) or env.startswith(f"{LOCAL_NAMESPACE}/")


def check_custom_env(env: str, env_kwargs: dict[str, Any]) -> None:
    """Gymnasium's env checker on an env tdrl did not write: its violations (assertions,
    wrong types) are one-line UserErrors; its warnings stay warnings."""
    if not is_custom(env):
        return
    from gymnasium.utils.env_checker import check_env

    made = make_env(env, **env_kwargs)
    try:
        check_env(made.unwrapped, skip_render_check=True)
    except Exception as e:  # the checker raises AssertionError, TypeError, ... for violations
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise UserError(f"env '{env}' does not follow the Gymnasium API: {first} "
                        f"(found by gymnasium.utils.env_checker.check_env)") from e
    finally:
        made.close()


register_envs()
