"""Many seeds in one process (`tdrl train ALGO --seeds`): a seed's numbers do not depend on which
seeds share the process, each seed's run dir evaluates like any run, a group resumes exactly."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import pytest
import torch

import tdrl
from tdrl import checkpoint
from tdrl.cli import main
from tdrl.errors import UserError
from tdrl.multiseed import resume_seeds, train_seeds

TINY: dict[str, Any] = {"actor_hidden": (32, 32), "critic_hidden": (32, 32), "batch_size": 32,
                        "learning_starts": 100, "buffer_size": 10_000, "log_every": 100,
                        "eval_episodes": 1, "checkpoint_every": 0}
NETS = ("actor", "critic", "critic_targ")
# A seed trained alone and inside a group runs the same arithmetic through batched products of
# another batch count, which may round differently by an ulp (≈ 6e-8 at these magnitudes);
# after 200 updates the parameters were seen to differ by ≤ 1e-7. A seed that reads another's
# data, noise or gradient moves by Adam-sized steps (≈ lr = 1e-3 per update) instead.
ATOL = 1e-5
# Through the env loop the ulps compound: actions differ by 1e-6, the states Pendulum reaches
# by 1e-5, and DDPG's actor, saturated at tanh ≈ ±1 where its gradients are tiny and Adam
# scales them to full steps, was seen to part by 4e-3 between update 250 and 300 (≤ 6e-8
# before). The loop test stops at 200 updates; `test_stacked_seed_sees_only_its_own_data`
# compares longer on identical data, where nothing compounds.
LOOP_STEPS = 300


def _group(algo: str, seeds: tuple[int, ...], run_dir: Path, **kw: Any) -> list[tdrl.TrainResult]:
    return train_seeds(algo, "Pendulum-v1", seeds, run_dir=run_dir, progress=False,
                       verbose=False, **{**TINY, **kw})


def _learner(run_dir: Path) -> dict[str, Any]:
    payload = checkpoint.load(checkpoint.latest_checkpoint(run_dir / "checkpoints"))
    return payload["state"]["agent"]


def _rows(run_dir: Path) -> dict[int, dict[str, str]]:
    with (run_dir / "metrics.csv").open() as f:
        return {int(r["step"]): r for r in csv.DictReader(f)}


@pytest.mark.parametrize("algo", ["sac", "td3", "ddpg"])
def test_seed_does_not_depend_on_the_other_seeds(algo: str, tmp_path: Path) -> None:
    alone = _group(algo, (3,), tmp_path / "alone", total_steps=LOOP_STEPS)[0]
    among = _group(algo, (0, 3, 5), tmp_path / "among", total_steps=LOOP_STEPS)
    assert [r.config.seed for r in among] == [0, 3, 5]
    a, b = _learner(alone.run_dir), _learner(among[1].run_dir)
    for key in NETS:
        for name, t in a["learner"][key].items():
            torch.testing.assert_close(b["learner"][key][name], t, atol=ATOL, rtol=0,
                                       msg=f"{key}.{name}")
    # same env, same actions up to the rounding of the actor's products, which Pendulum's
    # dynamics amplify over an episode (seen: ≤ 2e-5 on velocities up to 8); another seed's
    # actions would give a different trajectory altogether
    torch.testing.assert_close(b["buffer"]["obs"], a["buffer"]["obs"], atol=1e-3, rtol=0)
    assert alone.summary["eval_return_mean"] == pytest.approx(among[1].summary["eval_return_mean"],
                                                              rel=1e-4)
    rows_a, rows_b = _rows(alone.run_dir), _rows(among[1].run_dir)
    assert rows_a.keys() == rows_b.keys()
    for step in rows_a:
        for col in ("loss/q", "loss/pi", "train/episode_return"):
            if rows_a[step].get(col):
                assert float(rows_b[step][col]) == pytest.approx(float(rows_a[step][col]),
                                                                 rel=1e-3, abs=1e-4), (step, col)
    # the seeds of the group did train different agents (the comparison above is not vacuous)
    c = _learner(among[0].run_dir)
    w = "trunk.0.weight" if algo == "sac" else "0.weight"
    assert (c["learner"]["actor"][w] - b["learner"]["actor"][w]).abs().max() > 1e-2


def _tiny_actor_critic(algo: str) -> tuple[Any, Any, Any, Any]:
    """(module, learner class, Pendulum-shaped spaces, a small config) of SAC, TD3 or DDPG."""
    from tdrl.algos import ddpg, sac, td3
    from tdrl.envs.spaces import Spaces

    module = {"sac": sac, "td3": td3, "ddpg": ddpg}[algo]
    learner_cls = {"sac": sac.SAC, "td3": td3.TD3, "ddpg": ddpg.DDPG}[algo]
    spaces = Spaces(obs_shape=(3,), act_low=(-2.0,), act_high=(2.0,))
    return module, learner_cls, spaces, module.Config(actor_hidden=(32, 32),
                                                      critic_hidden=(32, 32), batch_size=16)


def _random_batch(gen: torch.Generator, n: int) -> Any:
    """n random Pendulum-shaped transitions, 10% of them terminal."""
    from tdrl.replay import Batch

    return Batch(torch.randn(n, 3, generator=gen), torch.rand(n, 1, generator=gen) * 2 - 1,
                 torch.randn(n, generator=gen), torch.randn(n, 3, generator=gen),
                 (torch.rand(n, generator=gen) < 0.1).float())


def _noise(seed: int) -> Any:
    """ξ / ε drawn from a generator of its own, shaped like `like` without a seed dimension."""
    gen = torch.Generator().manual_seed(seed)
    return lambda like: torch.randn(like.shape[-2:], generator=gen).expand_as(like)


@pytest.mark.parametrize("algo", ["sac", "td3", "ddpg"])
def test_stacked_update_is_the_single_seed_update(algo: str) -> None:
    """The stacked learner takes the algorithm's own steps: one seed stacked alone and the
    single-seed learner it came from, given the same batches and the same noise, stay equal
    to float error over many updates. (The tests above compare stacked seeds with stacked
    seeds, which a bug common to every stacked update would pass.)"""
    from tdrl.loops.multiseed import stack_states
    from tdrl.replay import Batch

    module, learner_cls, spaces, cfg = _tiny_actor_critic(algo)
    torch.manual_seed(0)
    single = learner_cls(cfg, spaces)
    start = {name: t.clone() for name, t in single.actor.state_dict().items()}
    stacked = module.stack_seeds([single], spaces, _noise(1))
    stacked.load_state_dict(stack_states([single.state_dict()]))
    single.randn_like = _noise(1)
    data = torch.Generator().manual_seed(2)
    for _ in range(40):
        batch = _random_batch(data, cfg.batch_size)
        single.update(batch)
        stacked.update(Batch(*(column.unsqueeze(0) for column in batch)))
    a, b = single.state_dict(), stacked.state_dict()
    for key in NETS:
        for name, t in a[key].items():
            torch.testing.assert_close(b[key][name][0], t, atol=1e-6, rtol=0,
                                       msg=f"{key}.{name}")
    # the actor did move, so the equality above is not that of two untouched networks
    assert max((a["actor"][name] - t).abs().max() for name, t in start.items()) > 1e-3


@pytest.mark.parametrize("algo", ["sac", "td3", "ddpg"])
def test_stacked_seed_sees_only_its_own_data(algo: str) -> None:
    """Seed 1 of a stack of three and the same seed stacked alone, given the same batches and
    noise for it (and other batches and noise for seeds 0 and 2), stay equal to float error
    through 200 updates: nothing of the other seeds reaches it."""
    from tdrl.loops.multiseed import stack_states
    from tdrl.replay import Batch

    module, learner_cls, spaces, cfg = _tiny_actor_critic(algo)
    torch.manual_seed(0)
    learners = [learner_cls(cfg, spaces) for _ in range(3)]
    noises = [_noise(seed) for seed in (7, 1, 9)]
    three = module.stack_seeds(learners, spaces, lambda like: torch.stack(
        [noise(like[k]) for k, noise in enumerate(noises)]))
    three.load_state_dict(stack_states([lrn.state_dict() for lrn in learners]))
    alone = module.stack_seeds([learners[1]], spaces, _noise(1))
    alone.load_state_dict(stack_states([learners[1].state_dict()]))
    data = torch.Generator().manual_seed(2)
    for _ in range(200):
        batches = [_random_batch(data, cfg.batch_size) for _ in range(3)]
        three.update(Batch(*(torch.stack(column) for column in zip(*batches, strict=True))))
        alone.update(Batch(*(column.unsqueeze(0) for column in batches[1])))
    a, b = alone.state_dict(), three.state_dict()
    for key in NETS:
        for name, t in a[key].items():
            torch.testing.assert_close(b[key][name][1], t[0], atol=1e-6, rtol=0,
                                       msg=f"{key}.{name}")


@pytest.mark.parametrize("algo", ["sac", "td3", "ddpg"])
def test_seed_starts_as_its_single_seed_run(algo: str, tmp_path: Path) -> None:
    # no update (learning_starts > total_steps): the networks are the initial ones and D holds
    # the uniform actions; both must be the single-seed run's, bit for bit
    kw = {**TINY, "learning_starts": 1_000, "eval_episodes": 0}
    single = tdrl.train(algo, "Pendulum-v1", seed=5, total_steps=250, run_dir=tmp_path / "one",
                        progress=False, verbose=False, **kw)
    group = train_seeds(algo, "Pendulum-v1", (2, 5), total_steps=250, run_dir=tmp_path / "g",
                        progress=False, verbose=False, **kw)
    a, b = _learner(single.run_dir), _learner(group[1].run_dir)
    for key in NETS:
        for name, t in a["learner"][key].items():
            assert torch.equal(t, b["learner"][key][name]), (key, name)
    for key in ("obs", "act", "rew", "next_obs"):
        assert torch.equal(a["buffer"][key], b["buffer"][key]), key


def test_seed_run_dir_evaluates_like_any_run(tmp_path: Path) -> None:
    results = _group("sac", (1, 2), tmp_path / "g", total_steps=300)
    for result in results:
        assert (result.run_dir / "config.yaml").is_file()
        assert result.run_dir == tmp_path / "g" / f"seed_{result.config.seed}"
        out = tdrl.evaluate(result.run_dir, episodes=1)
        assert out["algo"] == "sac" and out["seed"] == result.config.seed
        # the deterministic policy the group evaluated is the one its checkpoint holds
        assert out["return_mean"] == pytest.approx(result.summary["eval_return_mean"], abs=1e-6)
    assert main(["eval", str(results[0].run_dir), "--episodes", "1", "--json"]) == 0
    # a seed alone would continue with other noise draws than its group: refused, CLI and API
    assert main(["train", "--resume", str(results[0].run_dir)]) == 2
    with pytest.raises(UserError, match="is one seed of the group"):
        tdrl.train(resume=results[0].run_dir, progress=False, verbose=False)
    assert main(["eval", str(tmp_path / "g")]) == 2  # names a seed dir to evaluate instead
    assert main(["plot", str(tmp_path / "g")]) == 0  # the group's seeds, shaded
    assert (tmp_path / "g" / "learning_curves.png").is_file()


@pytest.mark.parametrize("algo", ["sac", "td3", "ddpg"])
def test_resumed_group_equals_uninterrupted(algo: str, tmp_path: Path) -> None:
    kw = {"eval_episodes": 0, "checkpoint_every": 160}
    full = _group(algo, (0, 3), tmp_path / "full", total_steps=480, **kw)
    _group(algo, (0, 3), tmp_path / "part", total_steps=300, **kw)  # stops mid-episode
    resumed = resume_seeds(tmp_path / "part", total_steps=480, progress=False, verbose=False)
    for a_run, b_run in zip(full, resumed, strict=True):
        a, b = _learner(a_run.run_dir), _learner(b_run.run_dir)
        for key in NETS:
            for name, t in a["learner"][key].items():
                assert torch.equal(t, b["learner"][key][name]), (key, name)
        assert torch.equal(a["buffer"]["obs"], b["buffer"]["obs"])
        assert torch.equal(a["noise"], b["noise"])  # the seed's ξ / ε generator
        rows_a, rows_b = _rows(a_run.run_dir), _rows(b_run.run_dir)
        assert rows_a.keys() == rows_b.keys()
        for step in rows_a:
            for col in ("loss/q", "train/episode_return"):
                assert rows_a[step].get(col) == rows_b[step].get(col), (step, col)


def test_group_resumes_from_the_newest_step_every_seed_has(tmp_path: Path) -> None:
    # a kill while the group wrote its checkpoints: seed 3 lacks the newest one
    kw = {"eval_episodes": 0, "checkpoint_every": 160}
    full = _group("sac", (0, 3), tmp_path / "full", total_steps=400, **kw)
    _group("sac", (0, 3), tmp_path / "part", total_steps=300, **kw)
    (tmp_path / "part" / "seed_3" / "checkpoints" / "step_0000000300.pt").unlink()
    resumed = resume_seeds(tmp_path / "part", total_steps=400, progress=False, verbose=False)
    for a_run, b_run in zip(full, resumed, strict=True):
        a, b = _learner(a_run.run_dir), _learner(b_run.run_dir)
        for name, t in a["learner"]["actor"].items():
            assert torch.equal(t, b["learner"]["actor"][name]), name


@pytest.mark.parametrize("args, words", [
    (["sac", "--seeds", "3-1"], "--seeds takes a range"),
    (["sac", "--seeds", "x"], "--seeds takes a range"),
    (["ppo", "--env", "CartPole-v1", "--seeds", "0-1"], "train ppo one seed at a time"),
    (["dqn", "--env", "CartPole-v1", "--seeds", "0-1", "--prioritized", "true"],
     "drop --prioritized"),
    (["dqn", "--env", "CartPole-v1", "--seeds", "0-1", "--network", "nature2015"],
     "stacks MLP Q-networks"),
    (["dqn", "--env", "CartPole-v1", "--seeds", "0-1", "--num-envs", "2"], "drop --num-envs"),
    (["sac", "--seed", "1", "--seeds", "0-1"], "either --seed N"),
    (["td3", "--seeds", "0-1", "--num-envs", "2"], "drop --num-envs"),
])
def test_bad_seeds_are_one_line_and_exit_2(args: list[str], words: str, tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", *args, "--run-dir", str(tmp_path / "g")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0], err
    assert not (tmp_path / "g").exists()


def test_dqn_image_observations_are_refused_in_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # a Dict observation with an image key, whose CNN is not stacked: refused before any dir
    args = ["train", "dqn", "--env", "tdrl/PointGoal-v0", "--env-kwargs", "discrete=true,image=true",
            "--seeds", "0-1", "--run-dir", str(tmp_path / "g"), "--quiet"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "stacks MLP Q-networks" in err[0], err
    assert not (tmp_path / "g").exists()


# ---- DQN ---------------------------------------------------------------------------------

# rounds of 8 gradient steps every 16 env steps, φ⁻ ← φ every 20 updates (mid-round, so the
# round's shared targets are split at the copy), on top of the CartPole preset (Double DQN,
# Huber, max_grad_norm 10)
DQN_TINY: dict[str, Any] = {"hidden_sizes": (32, 32), "batch_size": 32, "learning_starts": 100,
                            "buffer_size": 10_000, "log_every": 100, "eval_episodes": 1,
                            "checkpoint_every": 0, "train_freq": 16, "gradient_steps": 8,
                            "target_update_interval": 20}
DQN_NETS = ("q_net", "target_net")


def _dqn_group(seeds: tuple[int, ...], run_dir: Path, **kw: Any) -> list[tdrl.TrainResult]:
    return train_seeds("dqn", "CartPole-v1", seeds, run_dir=run_dir, progress=False,
                       verbose=False, **{**DQN_TINY, **kw})


def _dqn_agents(cfg: Any, n: int) -> list[Any]:
    """n DQNAgents of CartPole built from one torch seed (equal networks), with equal D."""
    import numpy as np

    from tdrl.algos.dqn import DQNAgent
    from tdrl.envs.vector import make_vec_env

    envs = make_vec_env("CartPole-v1", 1, {})
    agents = []
    for _ in range(n):
        torch.manual_seed(0)
        agents.append(DQNAgent(cfg, envs, torch.device("cpu")))
    envs.close()
    rng = np.random.default_rng(1)
    for _ in range(400):
        obs, next_obs = rng.normal(size=(2, 1, 4)).astype(np.float32)
        act, rew = rng.integers(2, size=1), rng.normal(size=1).astype(np.float32)
        terminated, truncated = rng.random(1) < 0.05, rng.random(1) < 0.02
        for agent in agents:
            agent.store(obs, act, rew, next_obs, terminated, truncated, next_obs)
    return agents


@pytest.mark.parametrize("variant", [
    {},  # Huber, plain target, φ's hand-written backward on the single-seed side
    {"double": True, "loss": "mse", "max_grad_norm": 0.5},  # clipping active on every step
    {"dueling": True, "n_step": 3, "tau": 0.5, "lr_end": 1e-4},
    {"optimizer": "rmsprop"},
])
def test_stacked_dqn_update_is_the_single_seed_update(variant: dict[str, Any]) -> None:
    """One seed stacked alone and the single-seed DQNAgent it came from, given the same D, the
    same sampler seed and the same rounds (g gradient steps each, φ⁻ refreshed every C), stay
    equal to float error; so do their ε-greedy actions from equal generators."""
    import numpy as np

    from tdrl.algos.dqn import Config, StackedDQN

    cfg = Config(env="CartPole-v1", hidden_sizes=(32, 32), batch_size=16, lr=1e-3,
                 total_steps=10_000, target_update_interval=12, **variant)
    single, alone = _dqn_agents(cfg, 2)
    start = {name: t.clone() for name, t in single.q_net.state_dict().items()}
    stacked = StackedDQN([alone])
    n_updates = 0
    for step in range(1_000, 4_000, 500):  # rounds of 8 gradient steps
        a = single.update(8, step, n_updates)
        b = stacked.update(8, step, n_updates)[0]
        n_updates += 8
        for key in ("loss/td", "debug/q_mean", "debug/grad_norm"):
            torch.testing.assert_close(b[key], a[key], atol=1e-5, rtol=1e-5, msg=key)
    stacked.unstack(0)
    for key in DQN_NETS:
        for name, t in getattr(single, key).state_dict().items():
            torch.testing.assert_close(getattr(alone, key).state_dict()[name], t, atol=1e-6,
                                       rtol=0, msg=f"{key}.{name}")
    one, two = single.optimizer.state_dict()["state"], alone.optimizer.state_dict()["state"]
    for i in one:
        for name in one[i]:
            torch.testing.assert_close(two[i][name], one[i][name], atol=1e-6, rtol=1e-4)
    # the network did move, so the equality above is not that of two untouched networks
    assert max((single.q_net.state_dict()[n] - t).abs().max() for n, t in start.items()) > 1e-3
    rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
    obs = np.random.default_rng(5).normal(size=(50, 1, 4)).astype(np.float32)
    for s, step in zip(obs, range(0, 2_000, 40), strict=True):  # ε from 1 down to 0.05
        assert single.explore(s, step, rng_a) == stacked.explore([s], step, [rng_b])[0]


def test_gradient_clipping_is_per_seed() -> None:
    from tdrl.fast import clip_grad_norm
    from tdrl.loops.multiseed import clip_grad_norm_per_seed

    gen = torch.Generator().manual_seed(0)
    # seed 0's gradient is far above the bound, seed 1's below it
    grads = [torch.randn(2, 5, 3, generator=gen), torch.randn(2, 3, generator=gen)]
    for g in grads:
        g[0] *= 10.0
        g[1] *= 0.05
    alone = [[g[k].clone() for g in grads] for k in range(2)]
    norms = clip_grad_norm_per_seed(grads, 1.0)
    for k in range(2):
        torch.testing.assert_close(norms[k], clip_grad_norm(alone[k], 1.0))
        for g, h in zip(grads, alone[k], strict=True):
            torch.testing.assert_close(g[k], h)
    assert norms[0] > 1.0 > norms[1]
    torch.testing.assert_close(grads[1][1], alone[1][1])  # seed 1 untouched by seed 0's norm


def test_dqn_seed_does_not_depend_on_the_other_seeds(tmp_path: Path) -> None:
    # DQN draws no torch noise (ε-greedy coins from the loop's generator, minibatches from the
    # sampler's), so a seed of a group is also `tdrl train dqn --seed 3`, to float error
    # (max_grad_norm 0.5 clips most steps: one norm over all seeds would show here)
    kw = {**DQN_TINY, "total_steps": 600, "max_grad_norm": 0.5}
    single = tdrl.train("dqn", "CartPole-v1", seed=3, run_dir=tmp_path / "one", progress=False,
                        verbose=False, **kw)
    alone = _dqn_group((3,), tmp_path / "alone", **kw)[0]
    among = _dqn_group((0, 3, 5), tmp_path / "among", **kw)
    assert [r.config.seed for r in among] == [0, 3, 5]
    a = _learner(single.run_dir)
    assert a["optimizer"]["state"][0]["step"] == alone.summary["updates"] == 248
    for other in (alone, among[1]):
        b = _learner(other.run_dir)
        for key in DQN_NETS:
            for name, t in a[key].items():
                assert b[key][name].shape == t.shape  # a single-seed run's shapes
                torch.testing.assert_close(b[key][name], t, atol=ATOL, rtol=0,
                                           msg=f"{key}.{name}")
        assert torch.equal(b["memory"]["base"]["act"], a["memory"]["base"]["act"])
        assert other.summary["updates"] == single.summary["updates"]
    rows_a, rows_b = _rows(alone.run_dir), _rows(among[1].run_dir)
    assert rows_a.keys() == rows_b.keys()
    for step in rows_a:
        for col in ("loss/td", "debug/grad_norm", "train/episode_return"):
            if rows_a[step].get(col):
                assert float(rows_b[step][col]) == pytest.approx(float(rows_a[step][col]),
                                                                 rel=1e-3, abs=1e-4), (step, col)
    # the group's seeds did train different agents (the comparisons above are not vacuous)
    c = _learner(among[0].run_dir)
    assert (c["q_net"]["head.0.weight"] - a["q_net"]["head.0.weight"]).abs().max() > 1e-2
    # a seed's run dir evaluates like any DQN run's: the greedy policy its checkpoint holds
    out = tdrl.evaluate(among[1].run_dir, episodes=1)
    assert out["algo"] == "dqn" and out["seed"] == 3
    assert out["return_mean"] == among[1].summary["eval_return_mean"]


def test_dqn_seed_starts_as_its_single_seed_run(tmp_path: Path) -> None:
    # no update (learning_starts > total_steps): the networks are the initial ones and D holds
    # the uniform actions; both must be the single-seed run's, bit for bit
    kw = {**DQN_TINY, "learning_starts": 1_000, "eval_episodes": 0}
    single = tdrl.train("dqn", "CartPole-v1", seed=5, total_steps=250, run_dir=tmp_path / "one",
                        progress=False, verbose=False, **kw)
    group = train_seeds("dqn", "CartPole-v1", (2, 5), total_steps=250, run_dir=tmp_path / "g",
                        progress=False, verbose=False, **kw)
    a, b = _learner(single.run_dir), _learner(group[1].run_dir)
    assert a.keys() == b.keys()  # the single-seed format: no extra key
    for key in DQN_NETS:
        for name, t in a[key].items():
            assert torch.equal(t, b[key][name]), (key, name)
    for key in ("obs", "act", "rew", "next_obs", "terminated"):
        assert torch.equal(a["memory"]["base"][key], b["memory"]["base"][key]), key
    assert torch.equal(a["sampler"]["generator"], b["sampler"]["generator"])


def test_resumed_dqn_group_equals_uninterrupted(tmp_path: Path) -> None:
    kw = {"eval_episodes": 0, "checkpoint_every": 160}
    full = _dqn_group((0, 3), tmp_path / "full", total_steps=480, **kw)
    _dqn_group((0, 3), tmp_path / "part", total_steps=300, **kw)  # stops mid-round, mid-episode
    resumed = resume_seeds(tmp_path / "part", total_steps=480, progress=False, verbose=False)
    for a_run, b_run in zip(full, resumed, strict=True):
        a, b = _learner(a_run.run_dir), _learner(b_run.run_dir)
        for key in DQN_NETS:
            for name, t in a[key].items():
                assert torch.equal(t, b[key][name]), (key, name)
        for name in ("exp_avg", "exp_avg_sq", "step"):
            assert torch.equal(a["optimizer"]["state"][0][name], b["optimizer"]["state"][0][name])
        assert torch.equal(a["memory"]["base"]["obs"], b["memory"]["base"]["obs"])
        assert torch.equal(a["sampler"]["generator"], b["sampler"]["generator"])
        rows_a, rows_b = _rows(a_run.run_dir), _rows(b_run.run_dir)
        assert rows_a.keys() == rows_b.keys()
        for step in rows_a:
            for col in ("loss/td", "train/epsilon", "train/episode_return"):
                assert rows_a[step].get(col) == rows_b[step].get(col), (step, col)
