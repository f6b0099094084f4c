"""`tdrl report`: per-config statistics over seeds, checked against values computed by hand."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import yaml

pytest.importorskip("rliable")

from tdrl.cli import main
from tdrl.experiments.report import collect_configs, summarise
from tdrl.experiments.sweep import SWEEP_FILE, SweepSpec, Trial, trial_label


def write_run(run: Path, cfg: dict, curve: list[tuple[int, float]]) -> None:
    run.mkdir(parents=True)
    (run / "config.yaml").write_text(yaml.safe_dump({"algo": "q_learning", **cfg}))
    rows = ["step,wall_time,eval/return_mean,train/loss"]
    rows += [f"{s},0.0,{v}," for s, v in curve] + [f"{curve[-1][0]},0.0,,0.5"]  # a row without it
    (run / "metrics.csv").write_text("\n".join(rows) + "\n")


def fake_sweep(out: Path, finals: dict[float, list[float]]) -> Path:
    """A sweep dir over `lr` whose run with seed s ends at finals[lr][s] (its best is +1 earlier)."""
    trials = []
    for lr, values in finals.items():
        for seed, final in enumerate(values):
            label = trial_label("tdrl/GridWorld-v0", {"lr": lr}, seed)
            cfg = {"env": "tdrl/GridWorld-v0", "lr": lr, "seed": seed}
            trials.append(Trial(label, "tdrl/GridWorld-v0", {"lr": lr}, seed, cfg))
            write_run(out / "runs" / label, cfg, [(0, 0.0), (50, final + 1), (100, final)])
    spec = SweepSpec("q_learning", ("tdrl/GridWorld-v0",), {"lr": list(finals)},
                     tuple(range(len(next(iter(finals.values()))))), {}, out, trials=tuple(trials))
    (out / SWEEP_FILE).write_text(json.dumps(spec.to_json()))
    return out


def test_statistics_by_hand(tmp_path: Path) -> None:
    out = fake_sweep(tmp_path / "sw", {0.1: [1.0, 2.0, 3.0, 4.0], 0.5: [10.0, 20.0, 30.0, 40.0]})
    report = summarise(collect_configs(out), "eval/return_mean", reps=500)
    a, b = report["configs"]
    assert (a["overrides"], b["overrides"]) == ({"lr": 0.1}, {"lr": 0.5})
    assert a["seeds"] == b["seeds"] == [0, 1, 2, 3]
    assert a["final"] == [1.0, 2.0, 3.0, 4.0] and a["best"] == [2.0, 3.0, 4.0, 5.0]
    assert a["final_mean"] == pytest.approx(2.5) and a["best_mean"] == pytest.approx(3.5)
    assert a["final_se"] == pytest.approx(math.sqrt(5 / 3) / 2)  # s = sqrt(5/3) over n = 4
    # IQM of 4 values: the 25% trimmed mean keeps the middle two, (2 + 3) / 2
    assert a["iqm"] == pytest.approx(2.5) and b["iqm"] == pytest.approx(25.0)
    lo, hi = a["iqm_ci"]
    assert 1.0 <= lo <= 2.5 <= hi <= 4.0 and lo < hi
    poi = report["probability_of_improvement"]
    assert poi["x"] == a["label"] and poi["p_x_beats_y"] == pytest.approx(0.0)  # every b run is higher
    assert poi["ci"] == pytest.approx([0.0, 0.0])


def test_probability_of_improvement_counts_pairs(tmp_path: Path) -> None:
    # x beats y in 3 of the 4 pairs (2>1, 4>1, 4>3; 2<3): P = 0.75
    out = fake_sweep(tmp_path / "sw", {0.1: [2.0, 4.0], 0.5: [1.0, 3.0]})
    poi = summarise(collect_configs(out), "eval/return_mean", reps=200)["probability_of_improvement"]
    assert poi["p_x_beats_y"] == pytest.approx(0.75)


def test_report_json_and_figure_from_the_cli(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = fake_sweep(tmp_path / "sw", {0.1: [1.0, 2.0], 0.5: [3.0, 4.0]})
    assert main(["report", str(out), "--json", "--reps", "200", "--out", str(tmp_path / "f.png")]) == 0
    data = json.loads(capsys.readouterr().out)
    assert [c["overrides"] for c in data["configs"]] == [{"lr": 0.1}, {"lr": 0.5}]
    assert [c["seeds"] for c in data["configs"]] == [[0, 1], [0, 1]]
    assert all(set(c) >= {"env", "final_mean", "iqm", "iqm_ci"} for c in data["configs"])
    assert (tmp_path / "f.png").stat().st_size > 0
    assert main(["report", str(out), "--reps", "200"]) == 0
    text = capsys.readouterr().out
    assert "IQM" in text and "P(tdrl/GridWorld-v0, lr=0.1 > tdrl/GridWorld-v0, lr=0.5)" in text


def test_a_folder_of_plain_runs_is_grouped_by_config_minus_seed(tmp_path: Path) -> None:
    for seed in range(2):
        write_run(tmp_path / f"a{seed}", {"env": "E-v0", "seed": seed, "env_kwargs": {"x": 1}},
                  [(0, 0.0), (10, 1.0)])
        write_run(tmp_path / f"b{seed}", {"env": "E-v0", "seed": seed, "env_kwargs": {"x": 2}},
                  [(0, 0.0), (10, 2.0)])
    configs = collect_configs(tmp_path)
    assert [(c.overrides, c.seeds) for c in configs] == [({"env_kwargs": {"x": 1}}, [0, 1]),
                                                         ({"env_kwargs": {"x": 2}}, [0, 1])]


def test_bad_input_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = fake_sweep(tmp_path / "sw", {0.1: [1.0], 0.5: [2.0]})
    assert main(["report", str(out), "--metric", "eval/nope"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "eval/return_mean" in err
    assert main(["report", str(tmp_path / "missing")]) == 2
    assert main(["report", str(tmp_path / "sw" / "runs")]) == 0  # a folder of runs works too


def test_intervals_are_reproducible(tmp_path: Path) -> None:
    # rliable resamples with NumPy's global RNG: the report seeds it, so two reports agree
    import numpy as np

    out = fake_sweep(tmp_path / "sw", {0.1: [1.0, 5.0, 2.0, 9.0, 4.0], 0.5: [3.0, 8.0, 1.0, 7.0, 6.0]})
    np.random.seed(1)
    first = summarise(collect_configs(out), "eval/return_mean", reps=300)
    np.random.seed(2)
    second = summarise(collect_configs(out), "eval/return_mean", reps=300)
    assert first == second
    assert first["configs"][0]["iqm_ci"][0] < first["configs"][0]["iqm_ci"][1]
