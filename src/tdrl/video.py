"""Recording videos without a display: pick MuJoCo's headless OpenGL backend before it is needed.

MuJoCo renders through an OpenGL context. With no display (a server, a container, CI) the GLFW
default cannot open one and rendering fails with `mujoco.FatalError: an OpenGL platform library
has not been loaded`; `MUJOCO_GL=egl` (GPU or Mesa) or `MUJOCO_GL=osmesa` (software) works.
When MUJOCO_GL is unset and there is no display, `select_gl_backend` tries EGL, then OSMesa, each
in a subprocess (a broken GL library can abort a process, not only raise) and sets MUJOCO_GL and
PYOPENGL_PLATFORM for this process to the first that creates a context. Classic-control envs
render through pygame (the `video` extra), Atari and tdrl's grasp env through their own
software renderers: neither needs OpenGL.
"""

from __future__ import annotations

import ctypes.util
import functools
import importlib.util
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

# (MUJOCO_GL value, library ctypes looks for, Debian/Ubuntu package that provides it)
GL_BACKENDS = (("egl", "EGL", "libegl1"), ("osmesa", "OSMesa", "libosmesa6"))
NO_BACKEND = ("recording a MuJoCo video without a display needs EGL or OSMesa: run apt-get install "
              "libegl1 (or libosmesa6), or set MUJOCO_GL to a backend that works here")


def has_display() -> bool:
    """A window system to render into (any non-Linux desktop counts as one)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def probe_gl_backend(name: str, timeout: float = 60.0) -> bool:
    """Whether MuJoCo can create an offscreen context with backend `name`, asked in a
    subprocess so that a library that crashes takes only the probe down."""
    code = (f"from mujoco.{name} import GLContext\n"
            "ctx = GLContext(8, 8)\nctx.make_current()\nctx.free()\n")
    env = {**os.environ, "MUJOCO_GL": name, "PYOPENGL_PLATFORM": name}
    try:
        done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                              timeout=timeout, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return done.returncode == 0


@functools.cache
def _first_working_backend() -> str | None:
    for name, library, _package in GL_BACKENDS:
        # the library check is free; only a backend whose library exists is worth a subprocess
        if ctypes.util.find_library(library) and probe_gl_backend(name):
            return name
    return None


def select_gl_backend() -> str | None:
    """MUJOCO_GL for this process: the user's own setting, nothing with a display or without
    MuJoCo, else the first headless backend that works (None when none does)."""
    if os.environ.get("MUJOCO_GL"):
        return os.environ["MUJOCO_GL"]
    if has_display() or importlib.util.find_spec("mujoco") is None:
        return None
    name = _first_working_backend()
    if name is not None:
        os.environ["MUJOCO_GL"] = name
        # PyOpenGL reads this once, on its first import: it must agree with MuJoCo's choice
        os.environ.setdefault("PYOPENGL_PLATFORM", name)
    return name


def is_gl_failure(error: BaseException) -> bool:
    """True for the errors MuJoCo's renderer raises when no OpenGL context can be made
    (mujoco.FatalError, PyOpenGL's NullFunctionError for a missing library, Gymnasium's
    "No OpenGL backend")."""
    module = type(error).__module__
    return module.startswith(("mujoco", "OpenGL")) or "opengl" in str(error).lower()


def no_backend_message() -> str:
    """What to install (or set) when MuJoCo cannot render here."""
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        return (f"MuJoCo could not render with MUJOCO_GL={chosen}: install its library "
                f"(apt-get install libegl1 for egl, libosmesa6 for osmesa) or unset MUJOCO_GL "
                f"so that tdrl picks one that works")
    return NO_BACKEND


def record_episodes(env_id: str, policy: Callable[[Any], Any], video_dir: str | Path,
                    episodes: int = 1, seed: int = 0, **env_kwargs: Any) -> list[Path]:
    """Record `episodes` of `policy` on `env_id` as MP4s in `video_dir` — what `tdrl eval
    --video` does for a run (a random policy will do: `lambda obs: env.action_space.sample()`)."""
    from tdrl.envs import make_env
    from tdrl.evaluation import evaluate_policy

    select_gl_backend()  # before the env exists: MuJoCo makes its renderer with the env
    env = make_env(env_id, render_mode="rgb_array", **env_kwargs)
    evaluate_policy(env, policy, episodes, seed=seed, video_dir=Path(video_dir))
    return sorted(Path(video_dir).glob("*.mp4"))
