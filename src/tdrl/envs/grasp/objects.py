"""Object sets for the grasping task, all from `pybullet_data` (no downloads).

- ``train``: procedural ``random_urdfs`` 000–799.
- ``test``: procedural ``random_urdfs`` 800–999, never seen in training.
- ``shapes``: a second held-out set of everyday small objects (cube, sphere, duck, teddy, lego
  brick, jenga block, domino, mug), each scaled to fit the Panda's 8 cm opening.

The random objects average ≈ 8×11×8 cm at scale 1; scaled by 0.5–0.6 most fit the gripper.
The user's own objects (``objects=PATH``) replace a split's: see `user_objects`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

SPLITS = ("train", "test", "shapes")
"""The valid values of the env's ``split`` argument."""

_TRAIN_RANGE = range(0, 800)
_TEST_RANGE = range(800, 1000)
_RANDOM_SCALE = (0.5, 0.6)


@dataclass(frozen=True)
class ObjectSpec:
    """One graspable object."""

    name: str
    """Short unique name, e.g. ``random_042`` or ``duck``."""
    urdf: str
    """Path relative to `pybullet_data.getDataPath()`, or absolute (the user's objects)."""
    scale: tuple[float, float]
    """Range of the uniform `globalScaling` drawn at each reset."""
    upright_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Roll, pitch, yaw (rad) that stand the mesh upright; the random yaw is applied after."""


# Scales chosen from each object's bounding box so its narrowest horizontal side is ≤ 6 cm.
_SHAPES = (
    ObjectSpec("cube", "cube_small.urdf", (0.9, 1.1)),  # 5 cm cube
    ObjectSpec("sphere", "sphere_small.urdf", (0.8, 0.9)),  # 6 cm ball
    ObjectSpec("duck", "duck_vhacd.urdf", (0.6, 0.7), (1.5707963, 0.0, 0.0)),  # y-up mesh
    ObjectSpec("teddy", "teddy_vhacd.urdf", (0.6, 0.7)),  # 8.4×10×7 cm
    ObjectSpec("lego", "lego/lego.urdf", (1.4, 1.6)),  # 3.4×3.4×2.5 cm
    ObjectSpec("jenga", "jenga/jenga.urdf", (0.9, 1.0)),  # 15×5×3 cm, lying flat
    ObjectSpec("domino", "domino/domino.urdf", (1.0, 1.2)),  # 0.6×2.5×5 cm, standing
    ObjectSpec("mug", "objects/mug.urdf", (0.5, 0.55)),  # 8.8×12.8×10.6 cm
)


def _random_urdf(index: int) -> ObjectSpec:
    return ObjectSpec(
        f"random_{index:03d}", os.path.join("random_urdfs", f"{index:03d}", f"{index:03d}.urdf"),
        _RANDOM_SCALE,
    )


def object_split(split: str) -> tuple[ObjectSpec, ...]:
    """The objects of ``split`` (one of `SPLITS`), in a fixed order."""
    if split == "train":
        return tuple(_random_urdf(i) for i in _TRAIN_RANGE)
    if split == "test":
        return tuple(_random_urdf(i) for i in _TEST_RANGE)
    if split == "shapes":
        return _SHAPES
    raise ValueError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)}")


def data_path() -> str:
    """Root of the `pybullet_data` package (imported lazily: it ships with pybullet)."""
    import pybullet_data

    return pybullet_data.getDataPath()
