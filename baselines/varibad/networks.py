"""VariBAD's networks: the belief encoder ``q(m | tau_:t)``, the reward and state decoders, and the policy on
the state and the belief.

Shapes: ``B`` meta-episodes, ``T`` steps, meta observations ``[obs (D), prev_action (A), prev_reward, flag]``
of ``D + A + 2`` dims (:mod:`shiftbench.meta_episode`), the policy's and decoders' state (:func:`markov_state`)
of ``S`` dims, latent ``L``.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import torch
from torch import nn

from baselines.normalizer import Normalizer

__all__ = [
    "BeliefEncoder",
    "BeliefPolicy",
    "Decoder",
    "markov_state",
    "markov_state_dim",
    "mlp",
    "split_meta_obs",
]


def mlp(sizes: Sequence[int], activation: type[nn.Module] = nn.ReLU) -> nn.Sequential:
    """Linear layers of ``sizes`` with ``activation`` after each but the last."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(itertools.pairwise(sizes)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(activation())
    return nn.Sequential(*layers)


def split_meta_obs(obs: torch.Tensor, action_dim: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(state [obs, flag] (..., D+1), prev_action (..., A), prev_reward (..., 1))`` of meta observations."""
    d = obs.shape[-1] - action_dim - 2
    state = torch.cat([obs[..., :d], obs[..., -1:]], dim=-1)
    return state, obs[..., d : d + action_dim], obs[..., d + action_dim : d + action_dim + 1]


def markov_state(obs: torch.Tensor, action_dim: int, displacement: bool = False) -> torch.Tensor:
    """The state the policy and the decoders see at each step of meta-episodes ``obs (..., T, D+A+2)``:
    ``[obs, flag]`` (``S = D + 1``), or with ``displacement`` ``[obs_t, obs_t - obs_{t-1}, flag]`` (``S = 2D + 1``),
    the displacement zero at the first step and where an inner episode starts (flag 1). VariBAD takes the
    observation for the environment's state given the task; where the observation leaves out a velocity
    (WindNav v1's point mass) the last displacement is that velocity, and the state is Markov again: the state its
    physics reconstructs from the last two positions (:meth:`~shiftbench.envs.base.NavPhysics.observed_state`)."""
    state = split_meta_obs(obs, action_dim)[0]
    if not displacement:
        return state
    position, flag = state[..., :-1], state[..., -1:]
    previous = torch.cat([position[..., :1, :], position[..., :-1, :]], dim=-2)
    return torch.cat([position, (position - previous) * (1 - flag), flag], dim=-1)


def markov_state_dim(obs_dim: int, displacement: bool = False) -> int:
    """``S``, the width of :func:`markov_state` for observations of ``obs_dim`` (``D``) dims."""
    return (2 if displacement else 1) * obs_dim + 1


class BeliefEncoder(nn.Module):
    """The posterior ``q(m | tau_:t) = N(mu_t, exp(logvar_t))``: a GRU over the embedded transitions
    ``(a_{t-1}, r_{t-1}, s_t)`` that each meta observation carries; its hidden state lives for the whole
    meta-episode (never reset at an inner episode's end). ``t = 0`` is the prior, the heads at the zero state.

    Args:
        state_dim: ``D + 1`` (observation and flag).
        action_dim: ``A``.
        latent_dim: ``L``.
        state_embed, action_embed, reward_embed: the embeddings' widths (ReLU).
        hidden: the GRU's width.
    """

    def __init__(
        self, state_dim: int, action_dim: int, latent_dim: int, state_embed: int, action_embed: int,
        reward_embed: int, hidden: int,
    ) -> None:  # fmt: skip
        super().__init__()
        self.action_dim, self.hidden = action_dim, hidden
        self.state_embed = nn.Sequential(nn.Linear(state_dim, state_embed), nn.ReLU())
        self.action_embed = nn.Sequential(nn.Linear(action_dim, action_embed), nn.ReLU())
        self.reward_embed = nn.Sequential(nn.Linear(1, reward_embed), nn.ReLU())
        self.gru = nn.GRU(state_embed + action_embed + reward_embed, hidden, batch_first=True)
        self.mu, self.logvar = nn.Linear(hidden, latent_dim), nn.Linear(hidden, latent_dim)

    def _embed(self, obs: torch.Tensor) -> torch.Tensor:
        state, action, reward = split_meta_obs(obs, self.action_dim)
        return torch.cat([self.state_embed(state), self.action_embed(action), self.reward_embed(reward)], dim=-1)

    def prior(self, n: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(mu (n, L), logvar (n, L), h (1, n, hidden))`` before any transition."""
        h = torch.zeros(1, n, self.hidden)
        return self.mu(h[0]), self.logvar(h[0]), h

    def step(self, obs: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The posterior after one more transition: meta observations ``(n, D+A+2)``, state ``h``."""
        out, h = self.gru(self._embed(obs).unsqueeze(1), h)
        return self.mu(out[:, 0]), self.logvar(out[:, 0]), h

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mu, logvar)`` of shape ``(B, T+1, L)`` for meta-episodes ``obs (B, T+1, D+A+2)``: index 0 is the
        prior, index ``t`` the posterior after the transitions of ``obs[:, 1..t]`` (as :meth:`step` gives)."""
        out, _ = self.gru(self._embed(obs[:, 1:]))
        h = torch.cat([torch.zeros(len(obs), 1, self.hidden), out], dim=1)
        return self.mu(h), self.logvar(h)


class Decoder(nn.Module):
    """``p(y | z, s_j, a_j, s_{j+1})`` as a mean (squared error): the reward decoder (``y`` = ``r_j``, output 1)
    or, without ``s_{j+1}`` among its inputs, the state decoder (``y`` = the next observation, output ``D``).
    Given the previous state and the action as well, a reward earned on an inner episode's last step decodes too
    (the meta observation after it shows the next episode's start)."""

    def __init__(self, input_dim: int, layers: Sequence[int], output_dim: int) -> None:
        super().__init__()
        self.net = mlp([input_dim, *layers, output_dim])

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.net(torch.cat(inputs, dim=-1))


class BeliefPolicy(nn.Module):
    """``pi(a | s, mu, logvar)`` and ``V(s, mu, logvar)``: state and belief each normalised (running
    statistics) and embedded (tanh), then separate actor and critic trunks (tanh); a Gaussian with ``tanh`` on
    the mean and a learned state-independent log standard deviation (initial standard deviation 1).

    Args:
        state_dim: ``S``.
        belief_dim: ``2 L`` (mean and log-variance).
        action_dim: ``A``.
        embed: the embeddings' width.
        layers: the trunks' widths.
    """

    def __init__(self, state_dim: int, belief_dim: int, action_dim: int, embed: int, layers: Sequence[int]):
        super().__init__()
        self.state_norm, self.belief_norm = Normalizer(state_dim), Normalizer(belief_dim)
        self.state_embed = nn.Sequential(nn.Linear(state_dim, embed), nn.Tanh())
        self.belief_embed = nn.Sequential(nn.Linear(belief_dim, embed), nn.Tanh())
        self.actor = nn.Sequential(mlp([2 * embed, *layers], nn.Tanh), nn.Tanh(), nn.Linear(layers[-1], action_dim))
        self.critic = nn.Sequential(mlp([2 * embed, *layers], nn.Tanh), nn.Tanh(), nn.Linear(layers[-1], 1))
        self.log_std = nn.Parameter(torch.zeros(action_dim))

    def forward(self, state: torch.Tensor, belief: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(action mean (..., A), value (...))``."""
        x = torch.cat([self.state_embed(self.state_norm(state)), self.belief_embed(self.belief_norm(belief))], -1)
        return torch.tanh(self.actor(x)), self.critic(x)[..., 0]

    def distribution(self, mean: torch.Tensor) -> torch.distributions.Normal:
        return torch.distributions.Normal(mean, self.log_std.exp().expand_as(mean))

    @torch.no_grad()
    def update_normalizers(self, state: torch.Tensor, belief: torch.Tensor) -> None:
        self.state_norm.update(state)
        self.belief_norm.update(belief)
