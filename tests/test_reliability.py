"""A run never loses work and never trains on garbage: damaged checkpoints and metrics, places
that cannot be written, and inputs that used to end in a traceback are each one line."""

from __future__ import annotations

import csv
import errno
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

import tdrl
from tdrl import checkpoint
from tdrl.api import resolve_config
from tdrl.errors import CheckpointError
from tdrl.logger import MetricsLogger, Progress, format_duration
from test_cli import assert_user_error as assert_one_line_error
from test_cli import run_cli


def overwrite_middle(path: Path, n: int = 64) -> None:
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle:middle + n] = bytes(255 - b for b in data[middle:middle + n])
    path.write_bytes(bytes(data))


def train_q_learning(capsys, run_dir: str, steps: int = 3000, every: int = 1000) -> Path:
    code, _, err = run_cli(capsys, "train", "q_learning", "--total-steps", str(steps),
                           "--checkpoint-every", str(every), "--log-every", "500",
                           "--run-dir", run_dir, "--quiet")
    assert code == 0, err
    return Path(run_dir)


def steps_in(run_dir: Path) -> list[int]:
    with (run_dir / "metrics.csv").open() as f:
        return [int(row["step"]) for row in csv.DictReader(f)]


# ---- checkpoints -------------------------------------------------------------------------


def test_eval_of_a_checkpoint_with_overwritten_bytes_is_one_line(capsys):
    run_dir = train_q_learning(capsys, "r")
    latest = checkpoint.latest_checkpoint(run_dir / "checkpoints")
    overwrite_middle(latest)
    assert_one_line_error(capsys, ["eval", "r"], latest.name, "corrupt", "SHA-256")


def test_resume_falls_back_past_a_damaged_checkpoint_with_one_warning(capsys):
    run_dir = train_q_learning(capsys, "r")
    (_, previous), (_, damaged) = checkpoint.list_checkpoints(run_dir / "checkpoints")[-2:]
    previous_step = checkpoint.load(previous)["step"]
    overwrite_middle(damaged)
    stale = run_dir / "checkpoints" / "step_0000004000.pt.x1y2z3.tmp"
    stale.write_bytes(b"a write killed half way")
    code, out, err = run_cli(capsys, "train", "--resume", "r", "--total-steps", "4000", "--quiet")
    assert code == 0, err
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and damaged.name in warnings[0] and str(previous) in warnings[0]
    assert "SHA-256 does not match" in warnings[0]
    assert "Traceback" not in err
    assert f"resuming r from step {previous_step}" in out
    assert not stale.exists()
    assert max(steps_in(run_dir)) == 4000


def test_resume_with_every_checkpoint_damaged_is_one_line(capsys):
    run_dir = train_q_learning(capsys, "r", steps=2000)
    for _, path in checkpoint.list_checkpoints(run_dir / "checkpoints"):
        overwrite_middle(path)
    assert_one_line_error(capsys, ["train", "--resume", "r"], "no intact checkpoint",
                          "without --resume")


@pytest.fixture
def dqn_run(capsys) -> Path:
    code, _, err = run_cli(capsys, "train", "dqn", "--env", "CartPole-v1", "--total-steps", "300",
                           "--learning-starts", "100", "--buffer-size", "1000", "--batch-size",
                           "16", "--hidden-sizes", "16", "--eval-episodes", "0", "--log-every", "100",
                           "--no-preset", "--run-dir", "d", "--quiet")
    assert code == 0, err
    return Path("d")


def _rewrite(path: Path, edit) -> None:
    payload = checkpoint.load(path)
    edit(payload["state"])
    checkpoint.save(path, payload["algo"], payload["step"], payload["state"], payload["config"])


def test_a_checkpoint_of_another_shape_is_one_line_for_eval_and_resume(capsys, dqn_run):
    path = checkpoint.latest_checkpoint(dqn_run / "checkpoints")

    def widen(state):
        q_net = state["agent"]["q_net"]
        name = next(k for k, v in q_net.items() if v.ndim == 2)
        q_net[name] = torch.zeros(q_net[name].shape[0] + 3, q_net[name].shape[1])

    _rewrite(path, widen)
    assert_one_line_error(capsys, ["eval", "d"], str(path), "does not match this config",
                          "size mismatch")
    assert_one_line_error(capsys, ["train", "--resume", "d", "--total-steps", "400"],
                          str(path), "does not match this config", "start a new run")


def test_a_checkpoint_missing_a_key_is_one_line_for_resume(capsys, dqn_run):
    path = checkpoint.latest_checkpoint(dqn_run / "checkpoints")
    _rewrite(path, lambda state: state["agent"].pop("target_net"))
    assert_one_line_error(capsys, ["train", "--resume", "d", "--total-steps", "400"],
                          "does not match this config", "KeyError", "target_net")


def test_read_only_run_dir_is_refused_before_any_work(capsys, monkeypatch):
    run_dir = train_q_learning(capsys, "r", steps=1000)
    config = (run_dir / "config.yaml").read_bytes()
    real_access = os.access
    refused = {Path("r"), Path("fresh")}
    # tests run as root, which passes every permission check: refuse the way the OS would
    monkeypatch.setattr(checkpoint.os, "access",
                        lambda p, mode: False if Path(p) in refused else real_access(p, mode))
    assert_one_line_error(capsys, ["train", "--resume", "r", "--total-steps", "2000"],
                          "run dir 'r' is not writable", "chmod u+w")
    assert (run_dir / "config.yaml").read_bytes() == config
    assert max(steps_in(run_dir)) == 1000  # nothing trained, nothing lost
    assert_one_line_error(capsys, ["train", "q_learning", "--run-dir", "fresh", "--quiet"],
                          "run dir 'fresh' is not writable", "another --run-dir")


def test_file_size_limit_is_one_line_not_a_silent_kill(tmp_path: Path):
    """`ulimit -f`: without SIGXFSZ ignored the kernel kills the process with no message."""
    script = ("import resource, sys\n"
              "soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)\n"
              "resource.setrlimit(resource.RLIMIT_FSIZE, (5000, hard))\n"
              "from tdrl.cli import main\n"
              "sys.exit(main(sys.argv[1:]))\n")
    proc = subprocess.run([sys.executable, "-c", script, "train", "q_learning", "--total-steps",
                           "1000", "--run-dir", "r", "--quiet"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "file size limit (ulimit -f)" in lines[0], proc.stderr


# ---- metrics.csv and TensorBoard ---------------------------------------------------------


def test_garbage_rows_in_metrics_csv_are_skipped_on_resume(capsys):
    run_dir = train_q_learning(capsys, "r")
    uninterrupted = steps_in(run_dir)
    lines = (run_dir / "metrics.csv").read_text().splitlines()
    width = len(lines[0].split(","))
    lines[2:2] = ["\x00garbage,not,a,row", "," * (width - 1), "abc" + "," * (width - 1),
                  "nan" + "," * (width - 1)]
    (run_dir / "metrics.csv").write_text("\n".join(lines) + "\n")
    checkpoint.latest_checkpoint(run_dir / "checkpoints").unlink()  # resume from an earlier one
    code, _, err = run_cli(capsys, "train", "--resume", "r", "--total-steps", "3000", "--quiet")
    assert code == 0, err
    assert "Traceback" not in err
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and "skipped 4 unparsable rows" in warnings[0], err
    assert steps_in(run_dir) == uninterrupted  # the garbage is gone, the rows are replayed once


def test_metrics_logger_survives_a_headerless_or_binary_file(tmp_path: Path, capsys):
    (tmp_path / "metrics.csv").write_bytes(b"\xff\xfe\x00\x01 binary\n1,2,3\n")
    logger = MetricsLogger(tmp_path, resume_step=10, tensorboard=False)
    assert logger.rows == [] and "no valid header" in capsys.readouterr().err
    logger.log(11, {"x": 1.0})
    assert steps_in(tmp_path) == [11]


def test_a_deleted_metrics_csv_is_named_on_resume(capsys):
    run_dir = train_q_learning(capsys, "r", steps=2000)
    (run_dir / "metrics.csv").unlink()
    step = checkpoint.load(checkpoint.latest_checkpoint(run_dir / "checkpoints"))["step"]
    code, _, err = run_cli(capsys, "train", "--resume", "r", "--total-steps", "2500", "--quiet")
    assert code == 0, err
    warnings = [line for line in err.splitlines() if line.startswith("warning:")]
    assert len(warnings) == 1 and f"history before step {step} is gone" in warnings[0], err
    assert min(steps_in(run_dir)) > step


def test_event_writer_thread_disk_full_prints_no_traceback(tmp_path: Path, monkeypatch):
    printed: list[BaseException] = []  # what Python's default hook would print as a traceback
    monkeypatch.setattr(threading, "excepthook", lambda args: printed.append(args.exc_value))
    logger = MetricsLogger(tmp_path)
    records = logger.writer._get_file_writer().event_writer._async_writer._writer

    def full(data: bytes) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    records.write = full
    logger.log(1, {"x": 1.0})
    worker = logger.writer._get_file_writer().event_writer._async_writer._worker
    worker.join(timeout=10)  # the thread hits the full disk and dies
    assert not worker.is_alive()
    with pytest.raises(OSError) as raised:
        logger.flush()  # ...and the same error reaches the thread that logs, for its one line
    assert raised.value.errno == errno.ENOSPC
    assert printed == []
    logger.writer = None  # its file writer is dead; nothing left to close

    def bug() -> None:
        raise RuntimeError("a real bug")

    thread = threading.Thread(target=bug)  # any other thread's error is still shown
    thread.start()
    thread.join()
    assert [str(e) for e in printed] == ["a real bug"]


# ---- inputs that used to end in a traceback ------------------------------------------------


def test_huge_total_steps_is_one_line(capsys):
    assert_one_line_error(capsys, ["train", "q_learning", "--total-steps",
                                   "99999999999999999999"], "total_steps", "2**63")


def test_eta_shows_days_and_never_overflows():
    assert format_duration(59) == "00:00:59"
    assert format_duration(90_061) == "1d 01:01:01"  # used to wrap to 01:01:01
    assert format_duration(86_400.0 * 10**15) == f"{10**15}d 00:00:00"  # past time.gmtime's range
    progress = Progress(2**63 - 1, "big", interactive=False, every_s=1e9)
    time.sleep(0.01)
    progress.update(1)
    assert "d " in progress.line() and "ETA" in progress.line()


@pytest.mark.parametrize("algo", ["q_learning", "dqn"])  # gymnasium.make and make_vec
def test_unknown_env_kwarg_value_is_one_line(capsys, algo):
    assert_one_line_error(capsys, ["train", algo, "--env", "FrozenLake-v1", "--env-kwargs",
                                   "map_name=9x9", "--total-steps", "5000", "--quiet"],
                          "does not know map_name='9x9'")
    assert not Path("runs").exists() or not any(Path("runs").iterdir())


def test_eval_on_cuda_without_a_gpu_gives_trains_message(capsys):
    if torch.cuda.is_available():
        pytest.skip("a CUDA GPU is visible here")
    assert run_cli(capsys, "train", "q_iteration", "--run-dir", "q", "--quiet")[0] == 0
    line = assert_one_line_error(capsys, ["eval", "q", "--device", "cuda"])
    assert "no CUDA GPU is visible" in line
    assert_one_line_error(capsys, ["eval", "q", "--device", "tpu"], "--device must be one of")


def test_abbreviated_flags_are_refused(capsys):
    run_dir = train_q_learning(capsys, "r", steps=1000)
    assert_one_line_error(capsys, ["train", "--resume", str(run_dir), "--checkpoint", "F.pt"],
                          "unknown option '--checkpoint'")
    assert_one_line_error(capsys, ["train", "q_learning", "--total", "100"],
                          "unknown option '--total'")
    assert_one_line_error(capsys, ["eval", str(run_dir), "--epi", "3"], "--epi")


def test_learning_starts_past_total_steps_warns(capsys):
    resolve_config("dqn", "CartPole-v1", total_steps=500, learning_starts=1000, use_preset=False)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "learning_starts (1000) >= total_steps (500)" in err[0]
    resolve_config("dqn", "CartPole-v1", total_steps=5000, learning_starts=1000, use_preset=False)
    resolve_config("q_learning", total_steps=10)  # no learning_starts: nothing to say
    assert capsys.readouterr().err == ""


def test_python_api_load_names_the_mismatch(dqn_run):
    path = checkpoint.latest_checkpoint(dqn_run / "checkpoints")
    _rewrite(path, lambda state: state["agent"].pop("q_net"))
    with pytest.raises(CheckpointError, match="does not match this config"):
        tdrl.load(dqn_run)


def test_eval_and_plot_paths_and_seeds_are_one_line(capsys):
    assert run_cli(capsys, "train", "q_iteration", "--run-dir", "q", "--quiet")[0] == 0
    assert_one_line_error(capsys, ["eval", "q", "--seed", "-5"], "--seed must be in [0, 2**63)")
    Path("a_file").write_text("not a folder")
    assert_one_line_error(capsys, ["eval", "q", "--video", "a_file/clips"],
                          "cannot create the --video folder 'a_file/clips'")
    assert_one_line_error(capsys, ["plot", "q", "--out", "a_file/curve.png"],
                          "cannot use 'a_file'", "check the path")
