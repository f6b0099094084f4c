"""The CLI in-process: user errors are one line with exit code 2; train/eval/plot/list work."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tdrl.cli import main


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def assert_user_error(capsys, argv: list[str], *fragments: str) -> str:
    """Exit 2 with exactly one `tdrl: error:` line holding every fragment; returns that line."""
    code, _, err = run_cli(capsys, *argv)
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tdrl: error: "), err
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


@pytest.mark.parametrize("argv, fragments", [
    (["train", "q_lerning"], ["unknown algorithm 'q_lerning'", "did you mean 'q_learning'"]),
    (["train", "q_learning", "--env", "CartPol-v1"], ["unknown env id 'CartPol-v1'", "CartPole-v1"]),
    (["train", "q_learning", "--gamma", "2"], ["gamma must be in [0, 1]"]),
    (["train", "q_learning", "--total-steps", "5e3"], ["total_steps must be an integer"]),
    (["train", "q_learning", "--gama", "0.5"], ["unknown option '--gama'", "--gamma"]),
    (["train", "q_learning", "--lr-schedule", "cosine"], ["lr_schedule must be one of"]),
    (["train", "q_learning", "--env", "CartPole-v1", "--no-preset"], ["needs Discrete", "dqn"]),
    (["train", "q_iteration", "--env", "CartPole-v1"], ["exposes no tabular model"]),
    (["train", "--resume", "no/such/run"], ["not a tdrl run directory"]),
    (["eval", "no/such/run"], ["does not exist"]),
    (["frobnicate"], ["unknown command 'frobnicate'"]),
    (["plot", "nowhere"], ["not a tdrl run directory"]),
])
def test_user_errors_are_one_line_exit_2(capsys, argv, fragments):
    assert_user_error(capsys, argv, *fragments)


def test_bad_preset_key_is_a_user_error(capsys, tmp_path: Path):
    preset = tmp_path / "bad.yaml"
    preset.write_text("gamma: 0.9\nepsilon: 0.1\n")
    assert_user_error(capsys, ["train", "q_learning", "--config", str(preset)], "unknown key 'epsilon'")


def test_corrupt_checkpoint_is_a_user_error(capsys):
    code, _, _ = run_cli(capsys, "train", "q_iteration", "--run-dir", "r", "--quiet")
    assert code == 0
    ckpt = sorted(Path("r/checkpoints").glob("step_*.pt"))[-1]
    ckpt.write_bytes(b"garbage")
    assert_user_error(capsys, ["eval", "r"], "truncated or corrupt")


def test_help_lists_every_field_with_doc_and_default(capsys):
    code, out, _ = run_cli(capsys, "train", "q_learning", "--help")
    assert code == 0
    for flag in ("--env", "--total-steps", "--lr-schedule", "--eps-start", "--checkpoint-every",
                 "--eval-episodes", "--log-every", "--seed"):
        assert flag in out
    # tabular methods do not offer the torch fields they would ignore
    assert "--device" not in out and "--num-envs" not in out
    assert "Step size α" in out and "(default: 0.9)" in out
    code, out, _ = run_cli(capsys, "train", "sac", "--help")
    assert code == 0 and "--device" in out and "--num-envs" in out and "--precision" in out


def test_train_eval_json_plot_list(capsys):
    code, out, _ = run_cli(capsys, "train", "q_learning", "--total-steps", "3000", "--run-dir",
                           "ql", "--quiet", "--seed", "2")
    assert code == 0 and "using preset" in out and "results in ql" in out
    code, out, _ = run_cli(capsys, "eval", "ql", "--episodes", "7", "--json")
    assert code == 0
    result = json.loads(out)  # exactly one JSON object on stdout
    assert result["episodes"] == 7
    assert {"return_mean", "return_std", "length_mean"} <= set(result)
    code, out, _ = run_cli(capsys, "plot", "ql", "--out", "curve.png")
    assert code == 0 and Path("curve.png").stat().st_size > 5_000
    code, out, _ = run_cli(capsys, "list")
    assert code == 0 and "q_iteration" in out and "tdrl/GridWorld-v0" in out and "FrozenLake-v1" in out


def test_existing_run_dir_is_not_overwritten(capsys):
    assert run_cli(capsys, "train", "q_iteration", "--run-dir", "same", "--quiet")[0] == 0
    assert_user_error(capsys, ["train", "q_iteration", "--run-dir", "same"], "--resume same")


def test_plot_shades_several_seeds(capsys):
    for seed in (0, 1, 2):
        run_cli(capsys, "train", "q_learning", "--total-steps", "2000", "--seed", str(seed),
                "--run-dir", f"s{seed}", "--quiet", "--eval-episodes", "0")
    code, _out, _ = run_cli(capsys, "plot", "s0", "s1", "s2", "--metric", "train/q_error_vs_dp",
                           "--out", "seeds.png")
    assert code == 0 and Path("seeds.png").is_file()


def test_eval_records_videos(capsys):
    pytest.importorskip("moviepy")
    assert run_cli(capsys, "train", "q_iteration", "--run-dir", "v", "--quiet")[0] == 0
    code, out, _ = run_cli(capsys, "eval", "v", "--episodes", "2", "--video", "clips")
    assert code == 0 and "return 1.000" in out
    assert len(list(Path("clips").glob("*.mp4"))) == 2


def test_refused_run_leaves_no_empty_run_dir(capsys):
    assert_user_error(capsys, ["train", "q_learning", "--env", "CartPole-v1", "--no-preset"],
                      "needs Discrete")
    assert not Path("runs").exists() or not any(Path("runs").iterdir())


def test_resume_with_an_override_extends_the_run(capsys):
    assert run_cli(capsys, "train", "q_learning", "--total-steps", "2000", "--run-dir", "ext",
                   "--quiet")[0] == 0
    code, out, err = run_cli(capsys, "train", "--resume", "ext", "--total-steps", "3000", "--quiet")
    assert code == 0, err
    assert "resuming ext from step 2000" in out
    steps = [int(line.split(",")[0]) for line in Path("ext/metrics.csv").read_text().splitlines()[1:]]
    assert max(steps) == 3000


def test_full_disk_is_a_user_error_other_os_errors_are_not(capsys, monkeypatch):
    import errno

    from tdrl import cli

    def write_on(errnum: int):
        def command(argv: list[str]) -> int:
            raise OSError(errnum, "No space left on device", "curves.png")
        return command

    monkeypatch.setitem(cli.COMMANDS, "plot", write_on(errno.ENOSPC))
    assert_user_error(capsys, ["plot", "runs/x"], "could not write 'curves.png'",
                      "no space left", "then start again")
    monkeypatch.setitem(cli.COMMANDS, "plot", write_on(errno.EIO))
    with pytest.raises(OSError):
        main(["plot", "runs/x"])
