"""The networks' way into a packed Dict observation (`tdrl.envs.dict_obs`).

`DictEncoder` cuts the packed vector back into its keys: vector and one-hot keys are passed on
as they are, each image key goes through its own CNN (pixels scaled by 1/255), and the results
are concatenated, as SB3's CombinedExtractor does. Images of at least 36×36 pixels get the Nature
CNN torso (Mnih et al. 2015) and a 256-unit ReLU layer; smaller ones two 3×3 convolutions (32
and 64 channels) before the same layer, since the Nature CNN's 8×8 stride-4 filter needs 36.
"""

from __future__ import annotations

import torch
from torch import nn

from tdrl.envs.dict_obs import ObsKey

IMAGE_FEATURES = 256


def channels_last(images: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) images laid out channels-last in memory (same shape and values): oneDNN's
    convolutions then run in its native layout, 1.3–1.4× faster for the Atari networks'
    forward + backward on one CPU core; the output follows the input's layout."""
    return images.contiguous(memory_format=torch.channels_last)


def image_torso(channels: int, height: int, width: int) -> nn.Sequential:
    """Convolutions for one (C, H, W) image key, then a ReLU layer of IMAGE_FEATURES units."""
    if min(height, width) >= 36:
        conv = nn.Sequential(nn.Conv2d(channels, 32, 8, stride=4), nn.ReLU(),
                             nn.Conv2d(32, 64, 4, stride=2), nn.ReLU(),
                             nn.Conv2d(64, 64, 3, stride=1), nn.ReLU(), nn.Flatten())
    else:
        conv = nn.Sequential(nn.Conv2d(channels, 32, 3), nn.ReLU(),
                             nn.Conv2d(32, 64, 3), nn.ReLU(), nn.Flatten())
    with torch.no_grad():
        flat = conv(torch.zeros(1, channels, height, width)).shape[1]
    return nn.Sequential(conv, nn.Linear(flat, IMAGE_FEATURES), nn.ReLU())


class DictEncoder(nn.Module):
    """(B, n) packed observations → (B, features): vector keys as they are, image keys by CNN."""

    def __init__(self, layout: tuple[ObsKey, ...]):
        super().__init__()
        self.layout = layout
        offsets, start = [], 0
        for key in layout:
            offsets.append((start, start + key.size))
            start += key.size
        self.offsets = offsets
        self.images = nn.ModuleDict({key.name: image_torso(*key.image_shape)
                                     for key in layout if key.kind == "image"})
        self.out_dim = sum(IMAGE_FEATURES if key.kind == "image" else key.size for key in layout)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        obs = obs.float()
        parts = []
        for key, (lo, hi) in zip(self.layout, self.offsets, strict=True):
            segment = obs[:, lo:hi]
            if key.kind != "image":
                parts.append(segment)
                continue
            img = segment.reshape(obs.shape[0], *key.shape) / 255.0  # not len(): export keeps B symbolic
            if key.channels_last:  # (B, H, W, C) as a camera gives it: already that layout
                img = img.permute(0, 3, 1, 2)
            parts.append(self.images[key.name](channels_last(img)))
        return torch.cat(parts, dim=1)
