"""The Atari pipeline (Gymnasium wrappers + ale-py) and a tiny `tdrl train dqn` run on Pong."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("ale_py")
pytest.importorskip("cv2")

from tdrl.algos.dqn import Config, make_eval_env, make_train_envs
from tdrl.atari import EpisodicLife, make_atari_env
from tdrl.cli import main
from tdrl.loops.offpolicy import game_scores


def test_training_pipeline_shapes_clipping_and_episodic_life():
    env = make_atari_env("ALE/Breakout-v5", training=True)
    assert env.observation_space.shape == (4, 84, 84)
    assert env.observation_space.dtype == np.uint8
    assert env.unwrapped._frameskip == 1  # AtariPreprocessing skips frames, not the ALE
    obs, _ = env.reset(seed=0)
    assert np.array_equal(obs[0], obs[3])  # a new episode's stack is padded with its first frame
    life_lost = False
    rng = np.random.default_rng(0)
    for _ in range(2_000):
        obs, rew, terminated, _truncated, _info = env.step(int(rng.integers(4)))
        assert rew in (-1.0, 0.0, 1.0)  # clipped to sign(r)
        if terminated:
            life_lost = True
            break
    assert life_lost
    lives = env.unwrapped.ale.lives()
    assert 0 < lives < 5  # a life was lost but the game goes on...
    env.reset()
    assert env.unwrapped.ale.lives() == lives  # ...and reset() did not restart it
    life_wrapper = env
    while not isinstance(life_wrapper, EpisodicLife):
        life_wrapper = life_wrapper.env
    assert not life_wrapper.game_over
    env.close()


def test_eval_env_plays_whole_games_with_real_scores():
    env = make_eval_env(Config(env="ALE/Pong-v5"))
    env.reset(seed=0)
    total, terminated, steps = 0.0, False, 0
    while not terminated and steps < 5_000:
        _, rew, terminated, _truncated, info = env.step(0)
        total += rew
        steps += 1
    assert terminated and total == -21.0  # standing still loses 0:21, the real Pong score
    assert info["game_score"] == -21.0
    env.close()


def test_vector_training_envs_report_real_game_scores_across_lives():
    envs = make_train_envs(Config(env="ALE/Breakout-v5", num_envs=1))
    assert envs.single_observation_space.shape == (4, 84, 84)
    envs.reset(seed=0)
    envs.action_space.seed(0)
    lives_ended, scores = 0, []
    for _ in range(3_000):
        _, _, terminated, _, infos = envs.step(envs.action_space.sample())
        lives_ended += int(terminated[0])
        scores += game_scores(infos)
        if scores:
            break
    envs.close()
    assert lives_ended == 5 and len(scores) == 1  # five "episodes" for learning, one game
    assert scores[0] >= 0.0


def test_cli_trains_dqn_on_pong(tmp_path):
    code = main(["train", "dqn", "--env", "ALE/Pong-v5", "--total-steps", "300",
                 "--learning-starts", "250", "--buffer-size", "1000", "--eval-episodes", "0",
                 "--run-dir", str(tmp_path / "pong"), "--quiet"])
    assert code == 0
    assert any((tmp_path / "pong" / "checkpoints").glob("step_*.pt"))
    rows = (tmp_path / "pong" / "config.yaml").read_text()
    assert "network: dqn2013" in rows  # the preset was applied


def test_a_lost_life_does_not_restart_the_game_in_the_shared_loop(tmp_path, monkeypatch):
    """One env: the loop's own seeded resets (for exact resume) happen at game overs only; a
    lost life goes on with the same game, as EpisodicLife intends."""
    import tdrl
    from tdrl.loops import offpolicy

    resets = []
    original = offpolicy._Loop.reset

    def counting_reset(self):  # type: ignore[no-untyped-def]
        resets.append(self.step)
        return original(self)

    monkeypatch.setattr(offpolicy._Loop, "reset", counting_reset)
    result = tdrl.train("dqn", env="ALE/Breakout-v5", run_dir=tmp_path / "b", total_steps=1_500,
                        learning_starts=5_000, buffer_size=2_000, eval_episodes=0,
                        progress=False, verbose=False)
    lives_lost = result.summary["episodes"]
    assert lives_lost >= 10  # random play loses lives quickly
    # a game has 5 lives: about one seeded reset per 5 episodes, not one per episode
    assert len(resets) <= lives_lost // 3 + 1, (len(resets), lives_lost)
