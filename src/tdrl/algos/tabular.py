"""Tabular RL from the lecture: Q-iteration by dynamic programming and sample-based Q-learning.

Bellman optimality equation (lecture):  Q*(s, a) = E_{s'~P}[ r(s, a) + γ max_a' Q*(s', a') ]
Q-iteration:   Q_0 = 0,  Q_{k+1}(s, a) = r(s, a) + γ Σ_s' P(s'|s, a) max_a' Q_k(s', a')
Policy:        a*(s) = argmax_a Q*(s, a)
Q-learning:    y = r + γ (1 − terminated) max_a' Q(s', a'),   Q(s, a) ← Q(s, a) + α (y − Q(s, a))
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from tdrl.config import RunConfig, run_defaults
from tdrl.envs import make_env
from tdrl.envs.model import TabularModel, grid_shape, tabular_model
from tdrl.errors import ConfigError, UserError
from tdrl.evaluation import Policy, episode_seed, evaluate_policy
from tdrl.plotting import FULL_PICTURE_SIDE, goal_cells, grid_table, plot_values_and_policy
from tdrl.run import EpisodeStats, Every, Run
from tdrl.utils import linear_schedule, rng_state, seed_everything, set_rng_state

# ---- the math ----------------------------------------------------------------------------


def bellman_backup(Q: np.ndarray, model: TabularModel, gamma: float) -> np.ndarray:
    """One sweep of Q-iteration over all (s, a) at once: r + γ Σ_s' P(s'|s,a)(1 − d) max_a' Q.

    `P_cont` is P with the transitions that end the episode removed: after them nothing more is
    earned, which is the lecture's (1 − d) factor. It is sparse (successor lists), so the sum
    over s' only visits the few s' that (s, a) can reach.
    """
    V = Q.max(axis=1)  # (S',) max_a' Q_k(s', a')
    # γ Σ_s' P(s'|s,a) V(s') = Σ_s' P(s'|s,a) γ V(s'): γ scales S numbers instead of S × A
    return model.r + model.P_cont @ (gamma * V)  # (S, A) = (S, A) + Σ_s' P_cont(s'|s, a) γ V(s')


def q_iteration_sweeps(model: TabularModel, gamma: float, tol: float, Q: np.ndarray
                       ) -> Iterator[tuple[np.ndarray, float]]:
    """Q_{k+1} = r + γ Σ_s' P(s'|s,a)(1 − d) max_a' Q_k(s', a') from Q, one (Q_{k+1}, residual
    max|Q_{k+1} − Q_k|) per sweep, until the residual falls below tol."""
    diff = np.empty_like(model.r)  # one buffer for Q_{k+1} − Q_k: no 2 fresh (S, A) arrays a sweep
    while True:
        Q_next = bellman_backup(Q, model, gamma)
        residual = float(np.abs(np.subtract(Q_next, Q, out=diff), out=diff).max())
        Q = Q_next
        yield Q, residual
        if residual < tol:
            return


def q_iteration(model: TabularModel, gamma: float, tol: float = 1e-10,
                max_sweeps: int = 10_000) -> tuple[np.ndarray, list[float]]:
    """Iterate the Bellman backup from Q_0 = 0 until the residual max|Q_{k+1} − Q_k| < tol."""
    Q, residuals = np.zeros_like(model.r), []
    for Q_k, residual in itertools.islice(q_iteration_sweeps(model, gamma, tol, Q), max_sweeps):
        Q = Q_k
        residuals.append(residual)
    return Q, residuals


def greedy_policy(Q: np.ndarray) -> np.ndarray:
    """a*(s) = argmax_a Q*(s, a) (first maximiser on ties)."""
    return Q.argmax(axis=1)


def q_learning_target(rew: float, next_q: np.ndarray, terminated: bool, gamma: float) -> float:
    """y = r + γ (1 − terminated) max_a' Q(s', a'); truncation still bootstraps."""
    return rew + gamma * (1.0 - float(terminated)) * float(next_q.max())


# ---- configs -----------------------------------------------------------------------------


def _check_gamma(gamma: float) -> None:
    if not 0.0 <= gamma <= 1.0:
        raise ConfigError(f"gamma must be in [0, 1], got {gamma}; pass --gamma 0.9")


@dataclass(frozen=True)
@run_defaults(env="tdrl/GridWorld-v0", total_steps=10_000, log_every=1, checkpoint_every=100)
class QIterationConfig(RunConfig):
    gamma: float = 0.9
    """Discount factor γ."""
    tol: float = 1e-10
    """Stop when the Bellman residual max|Q_{k+1} − Q_k| falls below this."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_gamma(self.gamma)
        if self.tol <= 0:
            raise ConfigError(f"tol must be > 0, got {self.tol}")


@dataclass(frozen=True)
@run_defaults(env="tdrl/GridWorld-v0", total_steps=50_000)
class QLearningConfig(RunConfig):
    gamma: float = 0.9
    """Discount factor γ."""
    lr: float = 0.5
    """Step size α (initial value for the decaying schedules)."""
    lr_schedule: Literal["constant", "linear", "visits"] = "constant"
    """constant α; linear to lr_end over total_steps; visits: α = lr / n(s, a)^lr_power."""
    lr_end: float = 0.01
    """Final α of the linear schedule."""
    lr_power: float = 0.8
    """Exponent ω of the visit-count schedule (Robbins–Monro needs 0.5 < ω ≤ 1)."""
    eps_start: float = 1.0
    """Initial ε of ε-greedy exploration."""
    eps_end: float = 0.05
    """Final ε."""
    exploration_fraction: float = 0.5
    """Fraction of total_steps over which ε decays linearly."""

    def __post_init__(self) -> None:
        super().__post_init__()
        _check_gamma(self.gamma)
        for name in ("lr", "lr_end", "eps_start", "eps_end", "exploration_fraction"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        if self.lr == 0.0:
            raise ConfigError("lr must be > 0; try --lr 0.5")
        if not 0.5 < self.lr_power <= 1.0:
            raise ConfigError(f"lr_power must be in (0.5, 1], got {self.lr_power}")


# ---- Q-iteration -------------------------------------------------------------------------


def train_q_iteration(cfg: QIterationConfig, run: Run) -> dict[str, Any]:
    env = make_env(cfg.env, **cfg.env_kwargs)
    model = tabular_model(env)
    state = run.resume_state
    Q = state["Q"].numpy() if state else np.zeros_like(model.r)
    residuals: list[float] = list(state["residuals"]) if state else []
    progress = run.progress(cfg.total_steps, "q_iteration")
    sweep = run.start_step
    every_log, every_ckpt = Every(cfg.log_every), Every(cfg.checkpoint_interval)
    clock = EpisodeStats(sweep)  # the charts/* columns every algorithm logs
    done = bool(residuals) and residuals[-1] < cfg.tol
    sweeps = q_iteration_sweeps(model, cfg.gamma, cfg.tol, Q)
    for Q, residual in itertools.islice(sweeps, 0 if done else cfg.total_steps - sweep):
        residuals.append(residual)
        sweep += 1
        if every_log.due(sweep - 1, sweep) or residual < cfg.tol:
            run.log(sweep, {"dp/bellman_residual": residual, **clock.metrics(sweep)})
        progress.update(sweep, residual=residual)
        if every_ckpt.due(sweep - 1, sweep):
            run.save_checkpoint(sweep, {"Q": Q, "residuals": residuals})
        if run.stop_requested:  # SIGINT / SIGTERM: checkpoint, then stop
            run.stop(sweep, {"Q": Q, "residuals": residuals})
    progress.close()
    run.save_checkpoint(sweep, {"Q": Q, "residuals": residuals})
    converged = bool(residuals) and residuals[-1] < cfg.tol
    summary = {"sweeps": sweep, "bellman_residual": residuals[-1] if residuals else 0.0,
               "converged": converged}
    if not converged:
        print(f"warning: not converged after {sweep} sweeps (residual {residuals[-1]:.2e} ≥ tol "
              f"{cfg.tol:g}); raise --total-steps or --tol")
    # on a large grid V* = γ^(d−1) falls below tol far from the goal: Q-iteration stops before
    # its values reach there, and every action there is worth 0
    tied = ~model.terminal & (Q.min(axis=1) == Q.max(axis=1))
    if tied.any():
        print(f"note: in {int(tied.sum()):,} of {len(Q):,} states all actions have the same Q, so "
              f"the greedy action there is arbitrary; a smaller --tol or a larger --gamma tells "
              f"them apart")
        summary["tied_states"] = int(tied.sum())
    return summary | _report(cfg, run, env, model, Q, "Q-iteration", sweep)


# ---- Q-learning --------------------------------------------------------------------------


def epsilon_greedy(q_row: np.ndarray, eps: float, rng: np.random.Generator) -> int:
    """A uniform action with probability ε, else argmax_a Q(s, a) with random tie-breaking
    (with Q_0 = 0 a fixed argmax would never explore)."""
    if rng.random() < eps:
        return int(rng.integers(len(q_row)))
    return int(rng.choice(np.flatnonzero(q_row == q_row.max())))


def train_q_learning(cfg: QLearningConfig, run: Run) -> dict[str, Any]:
    env = make_env(cfg.env, **cfg.env_kwargs)
    _require_discrete(env, cfg.env)
    rng = seed_everything(cfg.seed)
    env.action_space.seed(cfg.seed)
    model = _model_or_none(env)
    Q_star = q_iteration(model, cfg.gamma)[0] if model is not None else None
    Q = np.zeros((int(env.observation_space.n), int(env.action_space.n)))
    visits = np.zeros(Q.shape, dtype=np.int64)
    step, episode, stats = run.start_step, 0, EpisodeStats(run.start_step)
    if run.resume_state is not None:
        s = run.resume_state
        Q, visits, episode = s["Q"].numpy(), s["visits"].numpy(), int(s["episode"])
        stats.load_state_dict(s["stats"])
        set_rng_state(rng, s["rng"])

    def state() -> dict[str, Any]:
        return {"Q": Q.copy(), "visits": visits.copy(), "episode": episode, "rng": rng_state(rng),
                "stats": stats.state_dict()}

    def log(at: int, eps: float, alpha: float) -> None:
        metrics = {"train/epsilon": eps, "train/lr": alpha, **stats.metrics(at)}
        if Q_star is not None:
            metrics["train/q_error_vs_dp"] = float(np.abs(Q - Q_star).max())
        run.log(at, metrics)

    every_log, every_ckpt, ckpt_due = Every(cfg.log_every), Every(cfg.checkpoint_interval), False
    progress = run.progress(cfg.total_steps, "q_learning")
    while step < cfg.total_steps:
        start = step
        step, ep_return, done = _q_learning_episode(cfg, env, Q, visits, rng, step, episode,
                                                    every_log, log, progress)
        ckpt_due = ckpt_due or every_ckpt.due(start, step)
        if done:
            episode += 1
            stats.add([(ep_return, step - start)])
        if ckpt_due and done:  # at an episode end: the next reset is seeded, so resume is exact
            ckpt_due = False
            run.save_checkpoint(step, state())
        run.check_stop(step, state)  # SIGINT / SIGTERM: checkpoint, then stop
    progress.close()
    run.save_checkpoint(step, state())
    summary: dict[str, Any] = {"episodes": episode}
    if Q_star is not None:
        summary["q_error_vs_dp"] = float(np.abs(Q - Q_star).max())
    return summary | _report(cfg, run, env, model, Q, "Q-learning", step)


def _q_learning_episode(cfg: QLearningConfig, env: Any, Q: np.ndarray, visits: np.ndarray,
                        rng: np.random.Generator, step: int, episode: int, every_log: Every,
                        log: Any, progress: Any) -> tuple[int, float, bool]:
    """One episode (or what is left of the budget) of ε-greedy acting and Q-learning updates
    Q(s, a) ← Q(s, a) + α (y − Q(s, a)); returns (step, return, whether it ended)."""
    # seeding every reset from (seed, episode) makes a resumed run replay exactly
    obs, _ = env.reset(seed=episode_seed(cfg.seed, episode, stream=0))
    ep_return, done = 0.0, False
    while not done and step < cfg.total_steps:
        eps = linear_schedule(cfg.eps_start, cfg.eps_end,
                              cfg.exploration_fraction * cfg.total_steps, step)
        act = epsilon_greedy(Q[obs], eps, rng)
        next_obs, rew, terminated, truncated, _ = env.step(act)
        visits[obs, act] += 1
        alpha = _step_size(cfg, step, visits[obs, act])
        y = q_learning_target(float(rew), Q[next_obs], terminated, cfg.gamma)
        Q[obs, act] += alpha * (y - Q[obs, act])
        obs, step, ep_return = next_obs, step + 1, ep_return + float(rew)
        done = terminated or truncated
        if every_log.due(step - 1, step):
            log(step, eps, alpha)
        progress.update(step)
    return step, ep_return, done


def _step_size(cfg: QLearningConfig, step: int, n_visits: int) -> float:
    if cfg.lr_schedule == "linear":
        return linear_schedule(cfg.lr, cfg.lr_end, 1.0 * cfg.total_steps, step)
    if cfg.lr_schedule == "visits":
        return cfg.lr / n_visits**cfg.lr_power
    return cfg.lr


def _require_discrete(env: Any, env_id: str) -> None:
    import gymnasium as gym

    if not (isinstance(env.observation_space, gym.spaces.Discrete)
            and isinstance(env.action_space, gym.spaces.Discrete)):
        raise UserError(f"tabular Q-learning needs Discrete observations and actions; '{env_id}' "
                        f"has {env.observation_space} / {env.action_space}: use dqn instead")


def _model_or_none(env: Any) -> TabularModel | None:
    try:
        return tabular_model(env)
    except UserError:
        return None


# ---- shared output -----------------------------------------------------------------------


def _report(cfg: Any, run: Run, env: Any, model: TabularModel | None, Q: np.ndarray,
            title: str, step: int) -> dict[str, Any]:
    """Save Q, print values and policy, draw them, and evaluate the greedy policy."""
    np.save(run.dir / "q_table.npy", Q)
    policy = greedy_policy(Q)
    terminal = model.terminal if model is not None else np.zeros(len(Q), dtype=bool)
    V = Q.max(axis=1) * ~terminal
    out: dict[str, Any] = {}
    shape = grid_shape(env)
    if shape is not None and shape[0] * shape[1] == len(Q):
        picture_title = f"{title}: V* and greedy policy, {cfg.env}, γ={cfg.gamma}"
        if max(shape) <= FULL_PICTURE_SIDE:
            print(f"{title} on {cfg.env} (γ={cfg.gamma}): V*(s) and greedy policy a*(s)")
            goal = goal_cells(model.P, model.r, terminal) if model is not None else None
            print(grid_table(V, policy, shape, terminal, goal))
        else:  # a table of 10⁶ cells is no use on a terminal; the picture shows them all
            goal = None
            print(f"{title} on {cfg.env}: {shape[0]} × {shape[1]} grid, too large for the value "
                  f"table; values_policy.png draws V* with arrows on a sub-grid")
        tied = Q.min(axis=1) == Q.max(axis=1)  # no greedy action to draw
        out["picture"] = str(plot_values_and_policy(
            V, policy, shape, terminal, run.dir / "values_policy.png", picture_title, goal, tied))
    if cfg.eval_episodes:
        result = evaluate_policy(env, table_policy(Q), cfg.eval_episodes, seed=cfg.seed)
        run.log(step, {"eval/return_mean": result["return_mean"],
                       "eval/length_mean": result["length_mean"]})
        out |= {"eval_return_mean": result["return_mean"], "eval_length_mean": result["length_mean"]}
    return out


def table_policy(Q: np.ndarray) -> Policy:
    table = greedy_policy(Q)
    return lambda obs: int(table[int(obs)])


def load_policy(payload: dict[str, Any], device: str = "cpu") -> Policy:
    """Greedy policy from a q_iteration or q_learning checkpoint."""
    return table_policy(payload["state"]["Q"].numpy())
