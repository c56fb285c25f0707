"""Running standardisation of network inputs, carried in a module's ``state_dict``."""

from __future__ import annotations

import numpy as np
import torch
from stable_baselines3.common.running_mean_std import RunningMeanStd
from torch import nn

__all__ = ["Normalizer"]


class Normalizer(nn.Module):
    """Running mean and variance of inputs ``(..., dim)`` (sb3's ``RunningMeanStd``), kept as buffers so that a
    policy's ``state_dict`` carries them; :meth:`forward` standardises and clips to ``[-clip, clip]``."""

    def __init__(self, dim: int, clip: float = 10.0) -> None:
        super().__init__()
        self.clip = clip
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        rms = RunningMeanStd(shape=tuple(self.mean.shape))
        rms.mean, rms.var, rms.count = self.mean.numpy().copy(), self.var.numpy().copy(), float(self.count)
        rms.update(x.detach().reshape(-1, self.mean.shape[0]).double().numpy())
        self.mean.copy_(torch.from_numpy(np.asarray(rms.mean)))
        self.var.copy_(torch.from_numpy(np.asarray(rms.var)))
        self.count.fill_(rms.count)

    def std(self) -> torch.Tensor:
        return torch.sqrt(self.var + 1e-8).float()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.clamp((x - self.mean.float()) / self.std(), -self.clip, self.clip)
