"""What VPG and PPO share of the math: the policies π_θ(a|s) (categorical for Discrete actions,
diagonal Gaussian for Box), the value network, and the per-timestep estimators Ψ_t of the
lecture (R(τ), reward-to-go, GAE advantages). The losses built from them stay in `algos/vpg.py`
and `algos/ppo.py`; rollouts and the schedule are `tdrl.loops.onpolicy`'s.

Shapes: rollouts are time-major, (T, N, ...) with T steps of N sub-envs. `episode_end[t, i]` is 1
when sub-env i's episode ended at step t (terminated or truncated); with SAME_STEP autoreset the
observation stored at t + 1 then already belongs to the next episode.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from tdrl.encoders import DictEncoder, channels_last
from tdrl.envs.dict_obs import ObsKey
from tdrl.envs.spaces import Spaces
from tdrl.errors import UserError
from tdrl.fast import inference_forward
from tdrl.nets import mlp

ACTIVATIONS: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}
LOG_2PI = math.log(2.0 * math.pi)
Tensor = torch.Tensor
Pair = tuple[torch.Tensor, torch.Tensor]


# ---- policies ----------------------------------------------------------------------------



def diag_gaussian_log_prob(act: Tensor, mu: Tensor, log_std: Tensor) -> Tensor:
    """log π(a|s) = −½ (Σ_i ((a_i − μ_i)² / σ_i² + 2 log σ_i) + k log 2π) (lecture); (B,)."""
    k = act.shape[-1]
    z = (act - mu) * torch.exp(-log_std)  # (a − μ) / σ, (B, k)
    # Σ_i 2 log σ_i does not depend on the sample: summed once over k, not per row
    return -0.5 * (z.square().sum(-1) + k * LOG_2PI) - log_std.sum()


class StochasticPolicy(Protocol):
    """What the on-policy algorithms ask of a policy π_θ(a|s)."""

    def sample(self, obs: Tensor, generator: torch.Generator) -> Pair:
        """(a ~ π(·|s), log π(a|s)) for a batch of observations."""
        ...

    def log_prob_entropy(self, obs: Tensor, act: Tensor) -> Pair:
        """(log π(a|s), H[π(·|s)]), both (B,)."""
        ...

    def sampler(self) -> Callable[[Tensor, torch.Generator], Tensor]:
        """a ~ π(·|s) only, for one collection pass (the collector gets log π for the whole
        rollout at once afterwards); draws the same random numbers as `sample`."""
        ...

    def mode(self, obs: torch.Tensor) -> torch.Tensor:
        """The deterministic action used for evaluation (argmax / mean)."""
        ...


class CategoricalPolicy(nn.Module):
    """π_θ(a|s) = softmax(logits_θ(s))_a for Discrete action spaces; logits_θ is an MLP, or the
    given network (the Nature CNN for images)."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: tuple[int, ...],
                 activation: str = "tanh", logits_net: nn.Module | None = None):
        super().__init__()
        self.logits_net = logits_net if logits_net is not None else mlp(
            [obs_dim, *hidden, n_actions], ACTIVATIONS[activation])

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.log_softmax(self.logits_net(obs), dim=-1)  # (B, A) normalised log-probs

    def sample(self, obs: Tensor, generator: torch.Generator) -> Pair:
        logp_all = self(obs)
        # inverse-CDF sampling: a = #{k : F(k) < u}; a few vector ops, ~10x cheaper than
        # torch.multinomial on small batches
        u = torch.rand((obs.shape[0], 1), generator=generator)
        cdf = logp_all.exp().cumsum(-1)  # (B, A)
        act = (cdf < u).sum(-1, keepdim=True).clamp_(max=logp_all.shape[-1] - 1)  # (B, 1)
        return act.squeeze(-1), logp_all.gather(-1, act).squeeze(-1)

    def sampler(self) -> Callable[[Tensor, torch.Generator], Tensor]:
        logits_fn = inference_forward(self.logits_net)

        def draw(obs: Tensor, generator: torch.Generator) -> Tensor:
            u = torch.rand((obs.shape[0], 1), generator=generator)  # as in `sample`
            cdf = torch.softmax(logits_fn(obs), -1).cumsum_(-1)  # (B, A)
            return (cdf < u).sum(-1).clamp_(max=cdf.shape[-1] - 1)  # (B,)

        return draw

    def log_prob_entropy(self, obs: Tensor, act: Tensor) -> Pair:
        logp_all = self(obs)
        logp = logp_all.gather(-1, act.long().unsqueeze(-1)).squeeze(-1)
        entropy = -(logp_all.exp() * logp_all).sum(-1)
        return logp, entropy

    def mode(self, obs: torch.Tensor) -> torch.Tensor:
        return self.logits_net(obs).argmax(-1)


class GaussianPolicy(nn.Module):
    """π_θ(a|s) = N(μ_θ(s), diag σ²) with a state-independent, learned log σ (Box actions)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...],
                 activation: str = "tanh", log_std_init: float = 0.0,
                 mu_net: nn.Module | None = None):
        super().__init__()
        self.mu_net = mu_net if mu_net is not None else mlp([obs_dim, *hidden, act_dim],
                                                            ACTIVATIONS[activation])
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.mu_net(obs)

    def sample(self, obs: Tensor, generator: torch.Generator) -> Pair:
        mu = self.mu_net(obs)
        eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype)
        act = mu + self.log_std.exp() * eps  # unclipped: the env sees a clipped copy
        return act, diag_gaussian_log_prob(act, mu, self.log_std)

    def sampler(self) -> Callable[[Tensor, torch.Generator], Tensor]:
        mu_fn, std = inference_forward(self.mu_net), self.log_std.exp()  # σ: fixed for the pass

        def draw(obs: Tensor, generator: torch.Generator) -> Tensor:
            mu = mu_fn(obs)
            eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype)  # as in `sample`
            return eps.mul_(std).add_(mu)  # μ + σ ε

        return draw

    def log_prob_entropy(self, obs: Tensor, act: Tensor) -> Pair:
        mu = self.mu_net(obs)
        # H = Σ_i (log σ_i + ½ log 2πe), the same for every state
        entropy = (self.log_std + 0.5 * (LOG_2PI + 1.0)).sum().expand(mu.shape[0])
        return diag_gaussian_log_prob(act, mu, self.log_std), entropy

    def mode(self, obs: torch.Tensor) -> torch.Tensor:
        return self.mu_net(obs)


def orthogonal_init(module: nn.Module, head_gain: float) -> None:
    """Orthogonal weights (gain √2, last layer `head_gain`), zero biases (Engstrom et al. 2020);
    convolutions too, as in the PPO Atari reference."""
    layers = [m for m in module.modules() if isinstance(m, (nn.Linear, nn.Conv2d))]
    for i, layer in enumerate(layers):
        nn.init.orthogonal_(layer.weight, gain=head_gain if i == len(layers) - 1 else math.sqrt(2))
        nn.init.zeros_(layer.bias)


class NatureCNN(nn.Module):
    """Mnih et al. 2015's torso for (stack, H, W) uint8 images: 32 8×8/4, 64 4×4/2, 64 3×3/1
    convolutions, then a 512-unit ReLU layer and `out` linear outputs; pixels scaled by 1/255."""

    def __init__(self, obs_shape: tuple[int, ...], out: int):
        super().__init__()
        c = obs_shape[0]
        self.conv = nn.Sequential(nn.Conv2d(c, 32, 8, stride=4), nn.ReLU(),
                                  nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(),
                                  nn.Conv2d(64, 64, 3, stride=1), nn.ReLU(), nn.Flatten())
        with torch.no_grad():
            flat = self.conv(torch.zeros(1, *obs_shape)).shape[1]
        self.head = nn.Sequential(nn.Linear(flat, 512), nn.ReLU(), nn.Linear(512, out))

    def forward(self, obs: Tensor) -> Tensor:
        return self.head(self.conv(channels_last(obs.float() / 255.0)))


def is_image(info: Spaces) -> bool:
    return len(info.obs_shape) == 3


def dict_network(keys: tuple[ObsKey, ...], hidden: tuple[int, ...], activation: str,
                 out: int) -> nn.Sequential:
    """A packed Dict observation's `DictEncoder` (a CNN per image key), then an MLP."""
    encoder = DictEncoder(keys)
    return nn.Sequential(encoder, mlp([encoder.out_dim, *hidden, out], ACTIVATIONS[activation]))


def make_policy(info: Spaces, hidden: tuple[int, ...], activation: str,
                log_std_init: float = 0.0, ortho_init: bool = True) -> nn.Module:
    """π_θ for the env's spaces: an MLP over vectors (`hidden`, `activation`), the Nature CNN
    over (stack, H, W) images (Discrete actions), or for a Dict with image keys a CNN per image
    key followed by the MLP."""
    policy: nn.Module
    if info.image_keys:
        net = dict_network(info.obs_keys, hidden, activation, info.act_dim)
        policy = (CategoricalPolicy(info.obs_dim, info.act_dim, hidden, logits_net=net)
                  if info.discrete else
                  GaussianPolicy(info.obs_dim, info.act_dim, hidden, log_std_init=log_std_init,
                                 mu_net=net))
    elif is_image(info):
        if not info.discrete:
            raise UserError("vpg/ppo take image observations with Discrete actions; for Box "
                            "actions from pixels flatten the images or use features")
        policy = CategoricalPolicy(info.obs_dim, info.act_dim, hidden,
                                   logits_net=NatureCNN(info.obs_shape, info.act_dim))
    elif info.discrete:
        policy = CategoricalPolicy(info.obs_dim, info.act_dim, hidden, activation)
    else:
        policy = GaussianPolicy(info.obs_dim, info.act_dim, hidden, activation, log_std_init)
    if ortho_init:
        orthogonal_init(policy, head_gain=0.01)  # near-uniform / near-μ=0 start
    return policy


def make_value(obs_dim: int, hidden: tuple[int, ...], activation: str,
               ortho_init: bool = True, image_shape: tuple[int, ...] | None = None,
               keys: tuple[ObsKey, ...] = ()) -> nn.Module:
    """V_φ(s): an MLP with a scalar head, or its own Nature CNN for images, or its own CNNs for
    a Dict's image keys (the policy's are not shared, as SB3's share_features_extractor=False:
    one optimiser step still updates both)."""
    value: nn.Module
    if any(key.kind == "image" for key in keys):
        value = dict_network(keys, hidden, activation, 1)
    elif image_shape:
        value = NatureCNN(image_shape, 1)
    else:
        value = mlp([obs_dim, *hidden, 1], ACTIVATIONS[activation])
    if ortho_init:
        orthogonal_init(value, head_gain=1.0)
    return value


def make_networks(cfg: Any, info: Spaces) -> tuple[nn.Module, nn.Module]:
    """(π_θ, V_φ) for an on-policy config (hidden, activation, log_std_init, ortho_init)."""
    policy = make_policy(info, cfg.hidden, cfg.activation, cfg.log_std_init, cfg.ortho_init)
    value = make_value(info.obs_dim, cfg.hidden, cfg.activation, cfg.ortho_init,
                       image_shape=info.obs_shape if is_image(info) else None,
                       keys=info.obs_keys)
    return policy, value


# ---- normalisation -----------------------------------------------------------------------


# ---- return estimators Ψ_t ---------------------------------------------------------------


def reward_to_go(rew: torch.Tensor, episode_end: torch.Tensor, gamma: float = 1.0) -> torch.Tensor:
    """R̂_t = Σ_{t' ≥ t, same episode} γ^{t'−t} r_{t'}; (T, N) -> (T, N).

    The sum stops at the episode's end; a tail still running at the rollout's end sums only
    the rewards seen so far (callers either mask such tails out or bootstrap them).
    """
    return backward_recursion(rew, gamma * (1.0 - episode_end))


def backward_recursion(x: Tensor, decay: Tensor) -> Tensor:
    """y_t = x_t + decay_t · y_{t+1}, y_T = 0, backwards over the time axis; (T, N) -> (T, N).

    A loop over T in numpy on views of the tensors: the recursion is sequential in t, and
    per step a numpy op on N numbers costs a fraction of a torch op (6.6 -> 0.5 ms at T = 512).
    The same float32 operations in the same order as the torch loop, so the same numbers.
    """
    x_np, decay_np = x.numpy(), decay.numpy()
    out = np.empty_like(x_np)
    running = np.zeros_like(x_np[0])
    for t in range(x_np.shape[0] - 1, -1, -1):
        running = x_np[t] + decay_np[t] * running
        out[t] = running
    return torch.from_numpy(out)


def episode_return(rew: Tensor, episode_end: Tensor, gamma: float = 1.0) -> Tensor:
    """R(τ) = Σ_t γ^t r_t of the episode each step belongs to, broadcast to all its steps."""
    rtg = reward_to_go(rew, episode_end, gamma)
    out = torch.empty_like(rew)
    out[0] = rtg[0]  # a rollout starts an episode (the complete-episode collector resets)
    for t in range(1, rew.shape[0]):
        starts = episode_end[t - 1]  # the previous step ended an episode: a new one starts here
        out[t] = starts * rtg[t] + (1.0 - starts) * out[t - 1]
    return out


def next_state_values(values: torch.Tensor, last_values: torch.Tensor, terminated: torch.Tensor,
                      truncated: torch.Tensor, final_values: torch.Tensor) -> torch.Tensor:
    """V(s_{t+1}) for every step, as a target should see it; (T, N).

    0 after a termination; V(true final obs) after a truncation (info["final_obs"], since the
    stored next observation is already the reset one); V(s_T) of the observation after the
    rollout at its last step; otherwise the value stored for the next step.
    """
    nxt = torch.cat([values[1:], last_values.unsqueeze(0)], 0)
    nxt = torch.where(truncated.bool(), final_values, nxt)  # truncation still bootstraps
    return nxt * (1.0 - terminated)  # termination does not


def gae(rew: torch.Tensor, values: torch.Tensor, next_values: torch.Tensor,
        episode_end: torch.Tensor, gamma: float, lam: float) -> torch.Tensor:
    """GAE(γ, λ) advantages Â_t = Σ_l (γλ)^l δ_{t+l}, δ_t = r_t + γ V(s_{t+1}) − V(s_t).

    The sum stops at an episode's end (its δ already holds the right bootstrap, see
    `next_state_values`). λ = 1 gives Monte-Carlo returns minus V; λ = 0 the one-step TD error.
    """
    delta = rew + gamma * next_values - values  # (T, N)
    return backward_recursion(delta, gamma * lam * (1.0 - episode_end))  # Â_t = δ_t + γλ Â_{t+1}


def normalize(x: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    return (x - x.mean()) / (x.std() + eps)


