"""The user's own objects: ``PandaGraspEnv(objects=PATH)``, ``tdrl grasp expert --objects PATH``.

PATH is a folder (its ``*.urdf`` and ``*.obj`` files), a glob, or one file.

- A ``.urdf`` is loaded as written; its size is measured from its collision shapes.
- A bare ``.obj`` mesh (z up, metres) gets a URDF written for it, in a cache folder beside the
  Panda URDF copy: the mesh as its visual, a convex decomposition of it (PyBullet's V-HACD) as
  its collision shape (a single convex hull would fill a mug's opening), 0.1 kg, the inertia of
  its bounding box. ``.obj`` files that a ``.urdf`` of the same folder names are its meshes,
  not objects of their own, and are skipped.
- Every object is scaled (never enlarged) so that the narrower side of its horizontal bounding
  box is at most 6 cm, which the Panda's 8 cm opening closes around; each object's line on
  stderr says what was done. An object that would need shrinking more than 10× (narrowest side
  over 60 cm) is refused as too large to grasp: most likely its units are not metres.

A file that cannot be used (missing, empty, not a mesh, too large, rejected by PyBullet) costs
one warning line on stderr and the others still load; if none loads, `UserError`.
"""

from __future__ import annotations

import glob
import hashlib
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pybullet as pb

from tdrl.envs.grasp.objects import ObjectSpec
from tdrl.errors import UserError

FIT_WIDTH = 0.06
"""Objects are shrunk until the narrower side of their horizontal bounding box is this, m."""
MAX_SHRINK = 10.0
"""Shrinking by more than this is refused: the object is too large to grasp."""
MASS = 0.1
"""Mass of an object whose URDF tdrl writes, kg."""
_SUFFIXES = (".urdf", ".obj")
_MAX_VHACD_FACES = 200_000  # V-HACD on a bigger mesh takes minutes: use its convex hull

Report = Callable[[str], None]


def _stderr(message: str) -> None:
    print(f"tdrl: {message}", file=sys.stderr)


# what was already reported, per PATH and file state: a second env on the same objects (the
# evaluation env of a training run) loads them silently
_REPORTED: set[tuple[str, tuple[tuple[str, float, int], ...]]] = set()


def load_user_objects(path: str | os.PathLike[str], report: Report | None = None
                      ) -> tuple[ObjectSpec, ...]:
    """The usable objects under ``path`` (a folder, glob or file), in name order.

    ``report`` receives one line per object (what was done) and per refused file (why);
    by default they go to stderr, once per PATH and set of file versions.
    """
    text = os.fspath(path)
    files = _candidates(text)
    state = tuple((str(f), f.stat().st_mtime if f.exists() else 0.0,
                   f.stat().st_size if f.exists() else -1) for f in files)
    key = (text, state)
    if report is None:
        report = _stderr if key not in _REPORTED else (lambda _message: None)
        _REPORTED.add(key)
    specs: list[ObjectSpec] = []
    names: set[str] = set()
    for file in files:
        try:
            spec, note = _load_one(file)
        except _Refused as e:
            report(f"warning: skipping object '{file}': {e}")
            continue
        name, k = spec.name, 2
        while name in names:  # the same stem in two folders of a glob
            name, k = f"{spec.name}_{k}", k + 1
        names.add(name)
        specs.append(ObjectSpec(name, spec.urdf, spec.scale, spec.upright_rpy))
        report(f"object {name}: {note}")
    if not specs:
        raise UserError(f"objects='{text}': none of its {len(files)} file(s) can be grasped "
                        "(see the warnings above); pass .urdf files or .obj meshes in metres")
    return tuple(specs)


class _Refused(Exception):
    """A file that cannot be used; the message says why (and how to fix it)."""


def _candidates(text: str) -> list[Path]:
    """The files PATH names: a folder's .urdf/.obj files, a glob's matches, or the file."""
    path = Path(text).expanduser()
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in _SUFFIXES)
        meshes = _meshes_of_urdfs([p for p in files if p.suffix.lower() == ".urdf"])
        files = [p for p in files if p.resolve() not in meshes]
        if not files:
            raise UserError(f"objects='{text}': the folder holds no .urdf or .obj file; put "
                            "your objects there or pass a glob such as 'DIR/*/*.urdf'")
        return files
    if glob.has_magic(text):
        files = sorted(Path(p) for p in glob.glob(os.path.expanduser(text)))
        if not files:
            raise UserError(f"objects='{text}': the glob matches no file; check the pattern")
        return files
    if not path.exists():
        raise UserError(f"objects='{text}': no such file or folder; pass a folder or glob of "
                        ".urdf files or .obj meshes")
    return [path]


def _meshes_of_urdfs(urdfs: list[Path]) -> set[Path]:
    """Files that these URDFs name as meshes (resolved paths)."""
    named: set[Path] = set()
    for urdf in urdfs:
        try:
            body = urdf.read_text(errors="replace")
        except OSError:
            continue
        for part in body.split('filename="')[1:]:
            named.add((urdf.parent / part.split('"', 1)[0]).resolve())
    return named


def _load_one(file: Path) -> tuple[ObjectSpec, str]:
    """ObjectSpec of one file and a note of what was done; `_Refused` if it is unusable."""
    if not file.is_file():
        raise _Refused("missing or not a file")
    if file.stat().st_size == 0:
        raise _Refused("the file is empty")
    suffix = file.suffix.lower()
    if suffix not in _SUFFIXES:
        raise _Refused(f"'{suffix or file.name}' is neither .urdf nor .obj")
    if suffix == ".obj":
        vertices, faces = _read_obj(file)
        # the true size, without PyBullet's collision margins
        extent, scale = _fit(vertices.max(axis=0) - vertices.min(axis=0))
        urdf, collision = _write_urdf(file, vertices, faces)
        done = f"wrote {urdf} (collision: {collision})"
        _measure(urdf)  # PyBullet must accept it
    else:
        urdf, done = file.resolve(), "URDF as given"
        lo, hi = _measure(urdf)
        extent, scale = _fit(hi - lo)
    narrow = float(min(extent[0], extent[1]))
    size = " × ".join(f"{100 * scale * e:.1f}" for e in extent)
    fit = (f"scaled ×{scale:.3g} so its narrowest horizontal side ({100 * narrow:.1f} cm) is "
           f"{100 * scale * narrow:.1f} cm" if scale < 1.0 else "kept at scale 1")
    return ObjectSpec(file.stem, str(urdf), (scale, scale)), f"{done}; {fit}; {size} cm"


def _fit(extent: np.ndarray) -> tuple[np.ndarray, float]:
    """The bounding box (3,) and the scale that fits its narrower horizontal side to the
    gripper; `_Refused` if the object is flat or too large."""
    narrow = float(min(extent[0], extent[1]))
    if narrow <= 1e-4 or extent[2] <= 1e-4:
        raise _Refused(f"it is flat ({100 * extent[0]:.1f} × {100 * extent[1]:.1f} × "
                       f"{100 * extent[2]:.1f} cm): nothing to close the fingers on")
    scale = min(1.0, FIT_WIDTH / narrow)
    if scale < 1.0 / MAX_SHRINK:
        raise _Refused(f"too large to grasp: its narrowest horizontal side is {narrow:.2f} m, "
                       f"which would need shrinking {1 / scale:.0f}× (at most "
                       f"{MAX_SHRINK:.0f}×); give the mesh in metres")
    return extent, scale


def _read_obj(file: Path) -> tuple[np.ndarray, int]:
    """Vertices (V, 3) and the face count of a Wavefront .obj; `_Refused` if it is not one."""
    vertices, faces = [], 0
    try:
        with open(file, encoding="utf-8") as f:
            for line in f:
                if line.startswith("v "):
                    vertices.append([float(x) for x in line.split()[1:4]])
                elif line.startswith("f "):
                    faces += 1
    except UnicodeDecodeError as e:
        raise _Refused("not a Wavefront .obj mesh (binary data)") from e
    except (ValueError, IndexError) as e:
        raise _Refused(f"not a Wavefront .obj mesh (bad vertex line: {e})") from e
    if len(vertices) < 4 or faces == 0:
        raise _Refused(f"not a mesh: {len(vertices)} vertices, {faces} faces (a solid needs "
                       "≥ 4 vertices and some 'f' lines)")
    points = np.array(vertices, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(points)):
        raise _Refused("not a mesh: its vertices hold NaN or infinity")
    return points, faces


def _cache_dir(digest: str) -> Path:
    folder = Path(tempfile.gettempdir()) / f"tdrl_user_objects_{os.getuid()}" / digest
    folder.mkdir(parents=True, exist_ok=True)
    return folder


# V-HACD runs in a child process: it prints its usage text on stdout from C++ (which would
# corrupt ``--json`` output) and crashes outright on some meshes (seen on pybullet_data's
# random_urdfs/001/001.obj), which must cost a warning, not the caller's process
_VHACD = ("import sys, pybullet as pb; pb.connect(pb.DIRECT); "
          "pb.vhacd(sys.argv[1], sys.argv[2], sys.argv[3], resolution=100000)")


def _write_urdf(mesh: Path, vertices: np.ndarray, faces: int) -> tuple[Path, str]:
    """A URDF (cached by the mesh's content) for a bare mesh; and what its collision shape is."""
    body = mesh.read_bytes()
    folder = _cache_dir(hashlib.sha1(body).hexdigest()[:16])
    urdf = folder / f"{mesh.stem}.urdf"
    # the mesh without its material library: a missing .mtl makes PyBullet print on stdout at
    # every load; the URDF gives the colour instead
    visual = folder / "visual.obj"
    lines = body.decode("utf-8").splitlines(keepends=True)
    _atomic_write(visual, "".join(x for x in lines if not x.startswith(("mtllib", "usemtl"))))
    collision, failure = folder / "collision.obj", folder / "collision.failed"
    failed = failure.read_text() if failure.exists() else ""
    if not collision.exists() and not failed and faces <= _MAX_VHACD_FACES:
        tmp = folder / f"collision.{os.getpid()}.obj"
        try:
            done = subprocess.run([sys.executable, "-c", _VHACD, str(visual), str(tmp),
                                   str(folder / "vhacd.log")], capture_output=True, timeout=300,
                                  check=False)
            failed = f"V-HACD failed (exit {done.returncode})" if done.returncode else ""
        except subprocess.TimeoutExpired:
            failed = "V-HACD took over 300 s"
        if not failed and tmp.exists() and tmp.stat().st_size > 0:
            os.replace(tmp, collision)  # atomic: parallel workers never read half a file
        elif failed:
            _atomic_write(failure, failed)  # the next load need not crash it again
        tmp.unlink(missing_ok=True)
    elif faces > _MAX_VHACD_FACES:
        failed = f"{faces} faces, too many for V-HACD"
    if collision.exists():
        parts = sum(1 for line in collision.read_text().splitlines() if line.startswith("o "))
        collision_mesh, what = collision, f"{max(parts, 1)} convex part(s) by V-HACD"
    else:
        collision_mesh, what = visual, f"the mesh's convex hull ({failed or 'no V-HACD'})"
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    size, centre = hi - lo, (lo + hi) / 2
    # a solid box's inertia, I_xx = m (y² + z²) / 12, for the bounding box
    ixx, iyy, izz = (MASS * (size[(i + 1) % 3] ** 2 + size[(i + 2) % 3] ** 2) / 12
                     for i in range(3))
    xyz = " ".join(f"{c:.6g}" for c in centre)
    text = f"""<?xml version="1.0"?>
<robot name="{mesh.stem}">
  <link name="{mesh.stem}">
    <contact><lateral_friction value="1.0"/></contact>
    <inertial>
      <origin rpy="0 0 0" xyz="{xyz}"/>
      <mass value="{MASS}"/>
      <inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/>
    </inertial>
    <visual>
      <geometry><mesh filename="{visual}" scale="1 1 1"/></geometry>
      <material name="user"><color rgba="0.85 0.35 0.2 1"/></material>
    </visual>
    <collision>
      <geometry><mesh filename="{collision_mesh}" scale="1 1 1"/></geometry>
    </collision>
  </link>
</robot>
"""
    _atomic_write(urdf, text)
    return urdf, what


def _atomic_write(path: Path, text: str) -> None:
    """Write via a temp file and a rename: parallel workers never read half a file."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=path.suffix)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def _measure(urdf: Path) -> tuple[np.ndarray, np.ndarray]:
    """World bounding box (lo, hi) of a URDF loaded at scale 1; `_Refused` if PyBullet fails."""
    client = pb.connect(pb.DIRECT)
    try:
        try:
            body = pb.loadURDF(str(urdf), physicsClientId=client)
        except pb.error as e:
            raise _Refused(f"PyBullet cannot load it ({e}); check the URDF and its mesh "
                           "paths") from e
        boxes = [pb.getAABB(body, link, physicsClientId=client)
                 for link in range(-1, pb.getNumJoints(body, physicsClientId=client))]
    finally:
        pb.disconnect(physicsClientId=client)
    lo = np.min([b[0] for b in boxes], axis=0)
    hi = np.max([b[1] for b in boxes], axis=0)
    return lo, hi
