"""Random network distillation (Burda et al. 2019) on HyperX's hyper-states: a predictor regresses a fixed random
network; its error is high where it has seen few inputs, the novelty bonus."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from baselines.varibad.networks import mlp

__all__ = ["RandomNetworkDistillation"]


class RandomNetworkDistillation(nn.Module):
    """Novelty of inputs ``(..., input_dim)``: the squared error, averaged over ``output`` dims, of a trained
    predictor against a fixed random target (ReLU MLPs of ``layers``; the target's weights scaled by
    ``target_scale``, so its outputs are large enough to keep the bonus informative)."""

    def __init__(self, input_dim: int, layers: Sequence[int], output: int, target_scale: float) -> None:
        super().__init__()
        self.target = mlp([input_dim, *layers, output])
        self.predictor = mlp([input_dim, *layers, output])
        with torch.no_grad():
            for p in self.target.parameters():
                p.mul_(target_scale)
        self.target.requires_grad_(False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """The prediction error per input, ``(...)``: the bonus, and the predictor's loss (its mean)."""
        return ((self.predictor(x) - self.target(x)) ** 2).mean(-1)
