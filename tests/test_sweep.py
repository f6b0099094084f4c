"""`tdrl sweep` on an embedded local Ray (2 CPUs, one start for the whole module).

Each trial is an ordinary run dir; a trial whose process is killed is retried and resumes its
tdrl checkpoint, ending identical to an uninterrupted twin; a sweep whose driver is killed is
finished by `tdrl sweep --resume`; a bad grid is refused before any trial starts.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

ray = pytest.importorskip("ray")
pytest.importorskip("rliable")

from tdrl import checkpoint  # noqa: E402
from tdrl.api import evaluate, train  # noqa: E402
from tdrl.cli import main  # noqa: E402
from tdrl.experiments.sweep import TRIAL_FILE, load_spec, parse_seeds  # noqa: E402

GRID = ["--env", "tdrl/GridWorld-v0"]


@pytest.fixture(scope="module")
def ray_address():
    """One local Ray for every test here; `tdrl sweep` joins it instead of starting its own."""
    info = ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield info.address_info["gcs_address"]
    ray.shutdown()


def trial_info(out: Path) -> dict[str, dict]:
    return {p.parent.name: json.loads(p.read_text()) for p in sorted((out / "runs").glob(f"*/{TRIAL_FILE}"))}


@pytest.mark.parametrize("grid, words", [
    (["--grid", "lr="], ["--grid lr=", "empty value"]),
    (["--grid", "nosuch=1,2"], ["no config field 'nosuch'"]),
    (["--grid", "tau=0.01,0.02"], ["no config field 'tau'", "it is a field of"]),  # another's field
    (["--grid", "total_steps=1.5,2"], ["total_steps", "integer"]),  # wrong type
    (["--grid", "lr=0.1,0.1"], ["twice"]),
    (["--grid", "lr=2.0"], ["lr must be in [0, 1]"]),  # the Config's own validation
    (["--grid", "seed=1,2"], ["--seeds"]),
    (["--seeds", "4-1"], ["--seeds"]),
    (["--stack-seeds"], ["--stack-seeds", "not q_learning"]),  # no stacked q_learning
])
def test_bad_grid_is_one_line_before_any_trial(tmp_path: Path, capsys: pytest.CaptureFixture,
                                               grid: list[str], words: list[str]) -> None:
    out = tmp_path / "sw"
    argv = ["sweep", "q_learning", *GRID, "--seeds", "0-1", "--out", str(out), *grid]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("tdrl: error:"), err
    assert all(w in err for w in words), err
    assert not out.exists()  # nothing was planned or written, so no trial started
    assert not ray.is_initialized()


@pytest.mark.parametrize("args, words", [
    (["dqn", "--env", "CartPole-v1", "--prioritized", "true"], "drop --prioritized"),
    (["sac", "--env", "Pendulum-v1", "--num-envs", "2"], "drop --num-envs"),
])
def test_stack_seeds_limits_are_one_line_before_any_trial(
        args: list[str], words: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "sw"
    assert main(["sweep", *args, "--seeds", "0-1", "--stack-seeds", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err, err
    assert not out.exists() and not ray.is_initialized()


def test_seeds_parse() -> None:
    assert parse_seeds("0-4") == (0, 1, 2, 3, 4)
    assert parse_seeds("0-1,7") == (0, 1, 7)


def test_two_by_two_sweep_and_report(ray_address: str, tmp_path: Path,
                                     capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "sw"
    assert main(["sweep", "q_learning", *GRID, "--seeds", "0-1", "--grid", "lr=0.1,0.5",
                 "--total-steps", "3000", "--eval-episodes", "2", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "trials: 0 running, 4 done, 0 failed" in printed  # the progress table's last count
    info = trial_info(out)
    assert len(info) == 4 and all(i["status"] == "done" and i["attempts"] == 1 for i in info.values())
    # Tune received the metrics the trials logged (its own result files hold the reports)
    tune_results = list((out / "tune").glob("*/result.json"))
    assert len(tune_results) == 4
    assert all("step" in json.loads(p.read_text().splitlines()[-1]) for p in tune_results)
    # every trial is an ordinary run dir: tdrl eval works on it
    run = next((out / "runs").iterdir())
    assert evaluate(run, episodes=1)["algo"] == "q_learning"

    assert main(["report", str(out), "--json", "--reps", "200"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert [c["overrides"] for c in report["configs"]] == [{"lr": 0.1}, {"lr": 0.5}]
    assert [c["seeds"] for c in report["configs"]] == [[0, 1], [0, 1]]
    assert all(c["env"] == "tdrl/GridWorld-v0" and c["iqm"] is not None for c in report["configs"])


def test_stacked_seeds_are_one_trial_per_grid_point(ray_address: str, tmp_path: Path,
                                                    capsys: pytest.CaptureFixture) -> None:
    """--stack-seeds: each grid point's seeds train as one `--seeds` group (one trial), whose
    seed dirs are what `tdrl train sac --seeds` writes and what `tdrl report` reads."""
    from tdrl.multiseed import train_seeds

    out = tmp_path / "sw"
    flags = ["--total-steps", "300", "--learning-starts", "100", "--batch-size", "32",
             "--eval-episodes", "1", "--actor-hidden", "32,32", "--critic-hidden", "32,32",
             "--checkpoint-every", "0"]
    assert main(["sweep", "sac", "--env", "Pendulum-v1", "--seeds", "0-1", "--stack-seeds",
                 "--grid", "critic_lr=1e-3,3e-4", "--out", str(out), *flags]) == 0
    assert "2 seeds stacked in each trial" in capsys.readouterr().out
    info = trial_info(out)
    assert sorted(info) == ["Pendulum-v1_critic_lr=0.0003_s0-1", "Pendulum-v1_critic_lr=0.001_s0-1"]
    assert all(i["status"] == "done" for i in info.values())
    summary = next(iter(info.values()))["summary"]
    assert {"summary/seed_0/eval_return_mean", "summary/seed_1/eval_return_mean"} <= set(summary)
    assert summary["summary/eval_return_mean"] == pytest.approx(
        (summary["summary/seed_0/eval_return_mean"] + summary["summary/seed_1/eval_return_mean"]) / 2)
    # the trial is the group `tdrl train sac --seeds 0-1` trains, bit for bit
    trial = next(t for t in load_spec(out).trials if t.overrides == {"critic_lr": 0.001})
    direct = train_seeds("sac", "Pendulum-v1", (0, 1), run_dir=tmp_path / "direct",
                         progress=False, verbose=False, critic_lr=1e-3, use_preset=False,
                         **{k: v for k, v in trial.config.items()
                            if k not in ("env", "seed", "critic_lr")})
    for seed_dir, result in zip(trial.run_dirs(out / "runs"), direct, strict=True):
        a = checkpoint.load(checkpoint.latest_checkpoint(seed_dir / "checkpoints"))
        b = checkpoint.load(checkpoint.latest_checkpoint(result.run_dir / "checkpoints"))
        _assert_same(a["state"]["agent"]["learner"], b["state"]["agent"]["learner"])
    assert main(["report", str(out), "--json", "--reps", "200"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert [c["seeds"] for c in report["configs"]] == [[0, 1], [0, 1]]
    assert report["trial_status"] == {"done": 4}


def test_killed_trial_is_retried_and_ends_identical_to_its_twin(ray_address: str, tmp_path: Path,
                                                                capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "sw"
    fields = ["--total-steps", "400", "--checkpoint-every", "100", "--eval-episodes", "1",
              "--learning-starts", "100", "--batch-size", "32"]
    killed: list[int] = []

    def kill_after_first_checkpoint() -> None:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not killed:
            for info_path in (out / "runs").glob(f"*/{TRIAL_FILE}"):
                ckpts = checkpoint.list_checkpoints(info_path.parent / "checkpoints")
                if ckpts and ckpts[-1][0] < 400:  # mid-run: a checkpoint, not yet the last
                    pid = json.loads(info_path.read_text())["pid"]
                    os.kill(pid, signal.SIGKILL)
                    killed.append(ckpts[-1][0])
                    return
            time.sleep(0.02)

    killer = threading.Thread(target=kill_after_first_checkpoint, daemon=True)
    killer.start()
    assert main(["sweep", "sac", "--env", "Pendulum-v1", "--seeds", "0", "--out", str(out),
                 "--max-failures", "2", *fields]) == 0
    killer.join()
    assert killed, "the trial finished before it could be killed"
    assert "died; retrying it from its last checkpoint" in capsys.readouterr().out
    (info,) = trial_info(out).values()
    assert info["status"] == "done" and info["attempts"] == 2 and info["resumed"]

    # the uninterrupted twin: the same resolved config, trained in one go
    (trial,) = load_spec(out).trials
    config = {k: v for k, v in trial.config.items() if k != "env"}
    twin = train("sac", trial.env, run_dir=tmp_path / "twin", progress=False, verbose=False,
                 use_preset=False, **config)
    a = checkpoint.load(checkpoint.latest_checkpoint(out / "runs" / trial.label / "checkpoints"))
    b = checkpoint.load(checkpoint.latest_checkpoint(twin.run_dir / "checkpoints"))
    assert a["step"] == b["step"] == 400
    _assert_same(a["state"], b["state"])


def _assert_same(a: object, b: object, path: str = "state") -> None:
    if isinstance(a, torch.Tensor):
        assert isinstance(b, torch.Tensor) and torch.equal(a, b), path
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), path
        for k in a:
            _assert_same(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float) and a != a:
        assert b != b, path  # both NaN
    else:
        assert a == b, path


@pytest.mark.slow  # a second driver process (Python, tdrl and Ray imports): 20-50 s alone
def test_killed_driver_is_finished_by_resume(ray_address: str, tmp_path: Path,
                                             capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "sw"
    argv = ["sweep", "q_learning", *GRID, "--seeds", "0-3", "--total-steps", "10000",
            "--eval-episodes", "1", "--out", str(out), "--address", ray_address, "--quiet"]
    driver = subprocess.Popen([sys.executable, "-m", "tdrl", *argv], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and driver.poll() is None:
            statuses = [i["status"] for i in trial_info(out).values()]
            if "done" in statuses and list((out / "tune").glob("experiment_state-*.json")):
                break
            time.sleep(0.05)
        assert driver.poll() is None, "the sweep ended before its driver could be killed"
        driver.send_signal(signal.SIGKILL)
        driver.wait()
    finally:
        if driver.poll() is None:
            driver.kill()
    before = trial_info(out)
    finished = {k for k, v in before.items() if v["status"] == "done"}
    assert finished and len(finished) < 4  # some done, some not: resume has work to do
    stamps = {k: sorted((out / "runs" / k / "checkpoints").iterdir())[-1].stat().st_mtime_ns
              for k in finished}

    assert main(["sweep", "--resume", str(out), "--quiet"]) == 0
    after = trial_info(out)
    assert len(after) == 4 and all(v["status"] == "done" for v in after.values())
    for k in finished:  # what was finished is not run again
        assert after[k]["attempts"] == 1
        assert sorted((out / "runs" / k / "checkpoints").iterdir())[-1].stat().st_mtime_ns == stamps[k]
    assert "4 of 4 trials finished" in capsys.readouterr().out


def test_parallel_grasp_collection_equals_serial(ray_address: str) -> None:
    pytest.importorskip("pybullet")
    from tdrl.envs.grasp.collect import collect_demonstrations

    # DART noise on, so each episode's own noise stream is exercised too
    kwargs = {"episodes": 3, "seed": 5, "noise": 0.1, "num_points": 64, "progress": False}
    serial = collect_demonstrations(**kwargs)
    parallel = collect_demonstrations(**kwargs, workers=2)
    assert serial.keys() == parallel.keys()
    for key in serial:
        assert serial[key].dtype == parallel[key].dtype, key
        assert np.array_equal(serial[key], parallel[key]), key
    assert len(serial["episode_start"]) == 3 and serial["act"].std() > 0


def test_grasp_workers_flag_is_checked(capsys: pytest.CaptureFixture) -> None:
    pytest.importorskip("pybullet")
    assert main(["grasp", "collect", "--episodes", "1", "--out", "d.npz", "--workers", "0"]) == 2
    assert "--workers must be at least 1" in capsys.readouterr().err


@pytest.mark.slow  # 2 x 23 full episodes: about a minute on 2 cores
def test_parallel_grasp_collection_equals_serial_after_many_episodes(ray_address: str) -> None:
    # one env reused for 22 episodes ended episode 22 with a final observation 1e-4 away from a
    # fresh env's: the collector gives every episode a fresh env, and this is the case that showed it
    pytest.importorskip("pybullet")
    from tdrl.envs.grasp.collect import collect_demonstrations

    kwargs = {"episodes": 23, "seed": 0, "noise": 0.1, "progress": False}
    serial, parallel = collect_demonstrations(**kwargs), collect_demonstrations(**kwargs, workers=2)
    for key in serial:
        assert np.array_equal(serial[key], parallel[key]), key
