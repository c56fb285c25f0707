"""Recurrent actor and twin critic of off-policy RL2 (separate GRUs, as pomdp-baselines' ``rnn`` agents).

Inputs are meta-episode observations ``x_t = [obs_t, prev_action, prev_reward, flag]``; the GRU state carries
everything seen since the meta-episode began, across inner-episode boundaries. ``memory=False`` replaces the GRU
by a zero state: the memoryless positive control, which sees only ``x_t``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["RecurrentActor", "RecurrentCritic", "mlp"]

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


def mlp(sizes: list[int]) -> nn.Sequential:
    """Linear layers of ``sizes`` with ReLU between them (none after the last)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class _Memory(nn.Module):
    """A GRU over the history, or (``memory=False``, the memoryless control) a constant zero state."""

    def __init__(self, obs_dim: int, hidden: int, memory: bool) -> None:
        super().__init__()
        self.memory, self.hidden = memory, hidden
        if memory:
            self.gru = nn.GRU(obs_dim, hidden, batch_first=True)

    def forward(self, x: torch.Tensor, h0: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        if self.memory:
            return self.gru(x, h0)
        out = x.new_zeros((*x.shape[:-1], self.hidden))
        return out, out[:, -1:].transpose(0, 1).contiguous()


class RecurrentActor(nn.Module):
    """``pi(a_t | x_0..x_t)``: GRU over the history, then a tanh-squashed Gaussian head on ``[h_t, x_t]``.

    Args:
        obs_dim: dimension of ``x_t``.
        action_dim: dimension of the action (in ``[-1, 1]``).
        hidden: GRU state size.
        layers: sizes of the head's hidden layers.
    """

    def __init__(
        self, obs_dim: int, action_dim: int, hidden: int = 64, layers: tuple[int, ...] = (64, 64), memory: bool = True
    ) -> None:
        super().__init__()
        self.gru = _Memory(obs_dim, hidden, memory)
        self.head = mlp([hidden + obs_dim, *layers, 2 * action_dim])
        self.hidden, self.action_dim = hidden, action_dim

    def forward(self, x: torch.Tensor, h0: torch.Tensor | None = None) -> tuple[torch.Tensor, ...]:
        """``(mean, log_std, h_T)`` for ``x`` of shape ``(B, T, obs_dim)``; mean and log_std are ``(B, T, A)``."""
        out, h = self.gru(x, h0)
        mean, log_std = self.head(torch.cat([out, x], dim=-1)).chunk(2, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX), h

    @staticmethod
    def sample(mean: torch.Tensor, log_std: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised tanh-Gaussian action and its log-probability (summed over action dims)."""
        std = log_std.exp()
        u = mean + std * torch.randn_like(mean)
        action = torch.tanh(u)
        log_prob = (-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_prob = log_prob - (2 * (math.log(2) - u - nn.functional.softplus(-2 * u))).sum(-1)
        return action, log_prob


class RecurrentCritic(nn.Module):
    """Twin ``Q(x_0..x_t, a_t)``: one GRU over the history shared by two heads on ``[h_t, x_t, a_t]``."""

    def __init__(
        self, obs_dim: int, action_dim: int, hidden: int = 64, layers: tuple[int, ...] = (64, 64), memory: bool = True
    ) -> None:
        super().__init__()
        self.gru = _Memory(obs_dim, hidden, memory)
        self.q1 = mlp([hidden + obs_dim + action_dim, *layers, 1])
        self.q2 = mlp([hidden + obs_dim + action_dim, *layers, 1])

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """GRU outputs ``(B, T, hidden)`` for ``x`` of shape ``(B, T, obs_dim)``."""
        return self.gru(x)[0]

    def heads(self, h: torch.Tensor, x: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(Q1, Q2)``, each ``(B, T)``."""
        z = torch.cat([h, x, a], dim=-1)
        return self.q1(z).squeeze(-1), self.q2(z).squeeze(-1)
