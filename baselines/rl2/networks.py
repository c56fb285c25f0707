"""Recurrent actor and twin critic of off-policy RL2 (separate RNNs, as pomdp-baselines' ``rnn`` agents).

Inputs are meta-episode observations ``x_t = [obs_t, prev_action, prev_reward, flag]``; the RNN state carries
everything seen since the meta-episode began, across inner-episode boundaries. The cell is an LSTM by default, the
faster of the two on CPU (docs/measurements.md#rl2-cell). ``cell=None`` is the memoryless positive control, which
sees only ``x_t``. With ``normalized = D`` the first ``D`` entries of ``x_t`` (the env's observation) are
standardised by running statistics before anything sees them; the rest (action, reward, flag) are in ``[-1, 1]``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from baselines.normalizer import Normalizer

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


CELLS = {"lstm": nn.LSTM, "gru": nn.GRU}


class _Memory(nn.Module):
    """An LSTM or GRU over the history, or (``cell=None``, the memoryless control) a constant zero output.

    The state is ``None`` at a meta-episode's start (zeros), then whatever the cell returns: a tensor
    ``(1, B, hidden)`` for the GRU, a pair of them for the LSTM.
    """

    def __init__(self, obs_dim: int, hidden: int, cell: str | None) -> None:
        super().__init__()
        if cell is not None and cell not in CELLS:
            raise ValueError(f"cell must be one of {', '.join(CELLS)} or None, got {cell!r}")
        self.cell, self.hidden = cell, hidden
        if cell is not None:
            self.rnn = CELLS[cell](obs_dim, hidden, batch_first=True)

    def forward(self, x: torch.Tensor, state=None):
        if self.cell is not None:
            return self.rnn(x, state)
        return x.new_zeros((*x.shape[:-1], self.hidden)), None


class _RecurrentNet(nn.Module):
    """What the actor and the critic share: the memory over the history and their sizes (the heads are theirs).

    Args:
        obs_dim: dimension of ``x_t``.
        action_dim: dimension of the action (in ``[-1, 1]``).
        hidden: RNN state size.
        layers: sizes of the heads' hidden layers.
        cell: "lstm", "gru" or None (memoryless).
        normalized: how many leading entries of ``x_t`` are standardised (:meth:`inputs`); 0: none.
    """

    def __init__(
        self,
        obs_dim: int,
        action_dim: int,
        hidden: int = 64,
        layers: tuple[int, ...] = (64, 64),
        cell: str | None = "lstm",
        normalized: int = 0,
    ) -> None:
        super().__init__()
        if not 0 <= normalized <= obs_dim:
            raise ValueError(f"normalized must be in [0, obs_dim={obs_dim}], got {normalized!r}")
        self.memory = _Memory(obs_dim, hidden, cell)
        self.obs_dim, self.action_dim, self.hidden, self.layers = obs_dim, action_dim, hidden, tuple(layers)
        self.normalizer = Normalizer(normalized) if normalized else None

    def inputs(self, x: torch.Tensor) -> torch.Tensor:
        """``x (..., obs_dim)`` with its first ``normalized`` entries standardised and clipped (the rest as given)."""
        if self.normalizer is None:
            return x
        d = self.normalizer.mean.shape[0]
        return torch.cat([self.normalizer(x[..., :d]), x[..., d:]], dim=-1)


class RecurrentActor(_RecurrentNet):
    """``pi(a_t | x_0..x_t)``: an RNN over the history, then a tanh-squashed Gaussian head on ``[h_t, x_t]``
    (arguments: :class:`_RecurrentNet`'s)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.head = mlp([self.hidden + self.obs_dim, *self.layers, 2 * self.action_dim])

    def forward(self, x: torch.Tensor, state=None) -> tuple:
        """``(mean, log_std, state_T)`` for ``x`` of shape ``(B, T, obs_dim)``; mean, log_std are ``(B, T, A)``."""
        x = self.inputs(x)
        out, h = self.memory(x, state)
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


class RecurrentCritic(_RecurrentNet):
    """Twin ``Q(x_0..x_t, a_t)``: one RNN over the history shared by two heads on ``[h_t, x_t, a_t]`` (arguments:
    :class:`_RecurrentNet`'s)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        width = self.hidden + self.obs_dim + self.action_dim
        self.q1 = mlp([width, *self.layers, 1])
        self.q2 = mlp([width, *self.layers, 1])

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """RNN outputs ``(B, T, hidden)`` for ``x`` of shape ``(B, T, obs_dim)``."""
        return self.memory(self.inputs(x))[0]

    def heads(self, h: torch.Tensor, x: torch.Tensor, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(Q1, Q2)``, each ``(B, T)``."""
        z = torch.cat([h, self.inputs(x), a], dim=-1)
        return self.q1(z).squeeze(-1), self.q2(z).squeeze(-1)
