"""The user's own objects: ``objects=PATH`` / ``--objects PATH`` with .obj meshes and .urdf files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pybullet")

from tdrl.envs.grasp.env import PandaGraspEnv
from tdrl.envs.grasp.user_objects import load_user_objects
from tdrl.errors import UserError


def write_box(path: Path, size: tuple[float, float, float]) -> Path:
    """A closed box mesh, base on z = 0, centred in x and y."""
    x, y, z = size[0] / 2, size[1] / 2, size[2]
    corners = [(sx * x, sy * y, sz * z) for sz in (0, 1) for sy in (-1, 1) for sx in (-1, 1)]
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    lines = [f"v {a:.6f} {b:.6f} {c:.6f}" for a, b, c in corners]
    lines += [f"f {q[0] + 1} {q[1] + 1} {q[2] + 1}\nf {q[0] + 1} {q[2] + 1} {q[3] + 1}"
              for q in quads]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_cylinder(path: Path, radius: float, height: float, sides: int = 24) -> Path:
    """A closed cylinder mesh about the z axis, base on z = 0."""
    phi = 2 * np.pi * np.arange(sides) / sides
    ring = [(radius * np.cos(p), radius * np.sin(p)) for p in phi]
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for z in (0.0, height) for x, y in ring]
    lines += ["v 0 0 0", f"v 0 0 {height:.6f}"]
    bottom, top = 2 * sides + 1, 2 * sides + 2  # 1-based centre vertices
    for i in range(sides):
        j = (i + 1) % sides
        lines += [f"f {i + 1} {j + 1} {sides + j + 1}", f"f {i + 1} {sides + j + 1} {sides + i + 1}",
                  f"f {bottom} {j + 1} {i + 1}", f"f {top} {sides + i + 1} {sides + j + 1}"]
    path.write_text("\n".join(lines) + "\n")
    return path


URDF_POST = """<?xml version="1.0"?>
<robot name="post">
  <link name="post">
    <inertial><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" iyy="1e-4" iyz="0"
      izz="1e-4"/></inertial>
    <visual><origin xyz="0 0 0.04"/><geometry><box size="0.03 0.04 0.08"/></geometry></visual>
    <collision><origin xyz="0 0 0.04"/><geometry><box size="0.03 0.04 0.08"/></geometry>
    </collision>
  </link>
</robot>
"""


@pytest.fixture
def objects_dir(tmp_path: Path) -> Path:
    folder = tmp_path / "my objects"
    folder.mkdir()
    write_box(folder / "box.obj", (0.04, 0.08, 0.05))  # fits as it is
    write_cylinder(folder / "can.obj", radius=0.05, height=0.06)  # 10 cm across: shrink to 6
    (folder / "post.urdf").write_text(URDF_POST)
    (folder / "broken.obj").write_text("this is not a mesh\n")
    write_box(folder / "crate.obj", (1.2, 1.5, 0.8))  # 1.2 m: 20× too large
    (folder / "notes.txt").write_text("ignored: neither .urdf nor .obj\n")
    return folder


def test_folder_loads_meshes_and_urdf_and_refuses_bad_files(objects_dir: Path) -> None:
    lines: list[str] = []
    specs = load_user_objects(objects_dir, report=lines.append)
    by_name = {s.name: s for s in specs}
    assert sorted(by_name) == ["box", "can", "post"]
    assert by_name["box"].scale == (1.0, 1.0)
    assert by_name["can"].scale == pytest.approx((0.6, 0.6), abs=1e-9)  # 0.06 / 0.10
    assert by_name["post"].scale == (1.0, 1.0)
    assert Path(by_name["post"].urdf) == (objects_dir / "post.urdf").resolve()
    assert Path(by_name["can"].urdf).read_text().count("<mesh") == 2  # visual + collision
    warnings = [m for m in lines if m.startswith("warning:")]
    assert len(warnings) == 2 and all("\n" not in m for m in lines)
    assert any("broken.obj" in m and "not a mesh" in m for m in warnings)
    assert any("crate.obj" in m and "too large to grasp" in m for m in warnings)
    assert any(m.startswith("object can:") and "scaled ×0.6" in m for m in lines)


def test_glob_picks_only_the_matching_files(objects_dir: Path) -> None:
    specs = load_user_objects(str(objects_dir / "[bc]*.obj"), report=lambda _m: None)
    assert [s.name for s in specs] == ["box", "can"]  # broken.obj and crate.obj refused


def test_only_bad_files_is_one_user_error(tmp_path: Path) -> None:
    (tmp_path / "empty.obj").write_text("")
    (tmp_path / "junk.obj").write_bytes(b"\x00\xff\x10binary")
    lines: list[str] = []
    with pytest.raises(UserError, match="none of its 2 file") as info:
        load_user_objects(tmp_path, report=lines.append)
    assert "\n" not in str(info.value)
    assert sorted(m.split("'")[1].rsplit("/", 1)[1] for m in lines) == ["empty.obj", "junk.obj"]
    with pytest.raises(UserError, match="no such file or folder"):
        load_user_objects(tmp_path / "nowhere")


def test_urdf_meshes_in_the_same_folder_are_not_objects_of_their_own(tmp_path: Path) -> None:
    write_box(tmp_path / "block.obj", (0.03, 0.05, 0.04))
    (tmp_path / "block.urdf").write_text(URDF_POST.replace(
        '<box size="0.03 0.04 0.08"/>', '<mesh filename="block.obj"/>'))
    assert [s.name for s in load_user_objects(tmp_path, report=lambda _m: None)] == ["block"]


def test_a_mesh_that_crashes_vhacd_still_loads_with_its_convex_hull(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from tdrl.envs.grasp import user_objects

    # V-HACD segfaults on some meshes (pybullet_data's random_urdfs/001/001.obj): simulate it
    monkeypatch.setattr(user_objects, "_VHACD", "import os; os.abort()")
    monkeypatch.setattr(user_objects, "_cache_dir", lambda digest: tmp_path / "cache")
    (tmp_path / "cache").mkdir()
    write_box(tmp_path / "brick.obj", (0.05, 0.03, 0.02))
    lines: list[str] = []
    (spec,) = load_user_objects(tmp_path / "brick.obj", report=lines.append)
    assert "convex hull (V-HACD failed (exit -6))" in lines[0]
    assert 'filename="' + str(tmp_path / "cache" / "visual.obj") in Path(spec.urdf).read_text()


def test_env_grasps_the_users_objects_at_their_scale(objects_dir: Path) -> None:
    env = PandaGraspEnv(num_points=64, objects=str(objects_dir))
    try:
        seen = {}
        for seed in range(12):
            _, info = env.reset(seed=seed)
            # a convex shape's box grows when it turns, so measure it unturned
            b, body = env.scene.bullet, env.scene.object
            b.resetBasePositionAndOrientation(body, b.getBasePositionAndOrientation(body)[0],
                                              (0.0, 0.0, 0.0, 1.0))
            lo, hi = b.getAABB(body)
            seen.setdefault(info["object"], np.subtract(hi, lo))
        assert set(seen) == {"box", "can", "post"}
        # the can came out 6 cm across (plus ≤ 5 mm of collision margin per side)
        assert np.all((seen["can"][:2] >= 0.06) & (seen["can"][:2] < 0.07))
        assert 0.08 <= seen["post"][2] < 0.09
    finally:
        env.close()


def test_cli_expert_with_objects(objects_dir: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tdrl.envs.grasp.cli import main

    assert main(["expert", "--objects", str(objects_dir), "--episodes", "3", "--json"]) == 0
    captured = capsys.readouterr()
    result = json.loads(captured.out)  # stdout is JSON only: V-HACD's chatter is silenced
    assert result["env_kwargs"]["objects"] == str(objects_dir)
    assert result["success_rate"] >= 2 / 3
    assert captured.err.count("warning: skipping object") <= 2  # reported once per process


def test_cli_objects_that_all_fail_exit_2_with_one_error_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tdrl.envs.grasp.cli import main

    (tmp_path / "broken.obj").write_text("nope\n")
    assert main(["expert", "--objects", str(tmp_path), "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2  # the file's warning and the error
    assert "broken.obj" in err[0] and err[1].startswith("tdrl grasp: error: objects=")


def test_tdrl_eval_objects_flag_reaches_the_env(tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str]) -> None:
    from tdrl.cli import main

    (tmp_path / "junk.obj").write_text("no mesh here\n")
    shipped = Path(__file__).resolve().parents[1] / "pretrained" / "ga_ddpg"
    rc = main(["eval", str(shipped), "--objects", str(tmp_path), "--episodes", "1"])
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert rc == 2 and len(err) >= 2, captured
    assert "junk.obj" in err[-2] and err[-1].startswith("tdrl: error: objects=")
