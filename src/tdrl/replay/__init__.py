"""Replay memories, one package: each memory owns its cursor and its sampling RNG.

- `uniform.ReplayBuffer`: the lecture's D, uniform FIFO of (s, a, r, s', terminated) (DDPG, TD3,
  SAC).
- `nstep.VectorReplay`: vector observations from N envs with the per-step episode-end flags that
  n-step returns need (DQN).
- `frames.FrameReplay`: stacked Atari frames, each frame stored once (DQN on images).
- `samplers.UniformSampler` / `samplers.PrioritizedSampler`: draw slots from either memory.
- `grasp.GraspReplay` / `grasp.MixedSampler`: GA-DDPG's labelled grasping steps, D_expert and
  D_online (import `tdrl.replay.grasp` itself: it is not loaded with this package).

`Batch` names the lecture's transition (s, a, r, s', d) with d split honestly: only
`terminated` stops bootstrapping; a time-limit truncation is stored with terminated = 0 and its
true final observation as s', so the target still uses γ Q(s', ·).
"""

from tdrl.replay.frames import FrameReplay
from tdrl.replay.nstep import Sample, SlotMemory, VectorReplay, n_step_indices
from tdrl.replay.samplers import PrioritizedSampler, SumTree, UniformSampler
from tdrl.replay.uniform import Batch, ReplayBuffer, torch_dtype, uniform_indices

__all__ = ["Batch", "FrameReplay", "PrioritizedSampler", "ReplayBuffer", "Sample", "SlotMemory",
           "SumTree", "UniformSampler", "VectorReplay", "n_step_indices", "torch_dtype",
           "uniform_indices"]
