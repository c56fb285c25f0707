"""Task models of DiAMetR (appendix A): VAEs whose latent ``z ~ N(0, I)`` indexes tasks, so that an adversary
``q_phi(z)`` can imagine tasks outside the training support.

:class:`StructuredRewardVAE` is appendix A.1 (eq. 11) for sparse 0/1 rewards, :class:`StructuredDynamicsVAE`
appendix A.2 (eq. 12) for additive dynamics shifts (WindNav), :class:`VanillaRewardVAE` the unstructured reward
model of the Fig. 8 ablation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from baselines.rl2.networks import mlp

__all__ = [
    "LatentPrior",
    "StructuredDynamicsVAE",
    "StructuredRewardVAE",
    "VanillaRewardVAE",
    "active_dims",
    "gaussian_kl",
    "mean_rewarded_state",
]


def gaussian_kl(mu: torch.Tensor, log_var: torch.Tensor) -> torch.Tensor:
    """``KL(N(mu, exp(log_var)) || N(0, I))`` per row, summed over the latent dimensions, ``(B,)``."""
    return (0.5 * (mu**2 + log_var.exp() - 1.0 - log_var)).sum(-1)


class _TrajectoryEncoder(nn.Module):
    """``q_psi(z | trajectory)``: a GRU over per-step features, its last state mapped to ``(mu, log_var)``."""

    def __init__(self, input_dim: int, latent_dim: int, hidden: int) -> None:
        super().__init__()
        self.gru = nn.GRU(input_dim, hidden, batch_first=True)
        self.head = nn.Linear(hidden, 2 * latent_dim)

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        _, h = self.gru(features)
        mu, log_var = self.head(h[-1]).chunk(2, dim=-1)
        return mu, log_var.clamp(-10.0, 5.0)


def active_dims(posterior_means: torch.Tensor, threshold: float = 0.01) -> list[int]:
    """The latent dims a task model uses: those whose posterior mean varies over the data, ``Var_x E[z_j | x] >
    threshold`` (the "active units" of Burda et al., 2016, with their 0.01), for ``(N, latent_dim)`` posterior means.
    The others carry no task: the decoder learned to ignore them, so moving ``q_phi`` there changes nothing but the
    KL. At least the most active dim is returned."""
    variance = posterior_means.var(dim=0)
    dims = [int(j) for j in torch.nonzero(variance > threshold).flatten()]
    return dims or [int(variance.argmax())]


@dataclass(frozen=True, eq=False)
class LatentPrior:
    """The Gaussian ``N(mean, scale scale^T)`` that a member's imagined latents are drawn relative to: the
    adversary draws ``u`` (``u ~ N(0, I)`` at KL 0) and the task is ``z = mean + scale u``. KL is invariant under
    this invertible affine map, so ``KL(q_phi(u) || N(0, I)) = KL(q_phi(z) || N(mean, scale scale^T))``: an
    epsilon is a budget against this Gaussian.

    :meth:`standard` is eq. 10's ``p_train = N(0, I)``, the prior the VAE was fitted against. :meth:`aggregate`
    is the aggregate posterior of the train trajectories, ``q(z) = E_x q_psi(z | x)``, moment-matched: where a
    VAE's posteriors fill only part of ``N(0, I)`` (a likelihood much sharper than the prior), ``N(0, I)``'s draws
    are tasks unlike any train task, while the aggregate posterior's are train-like.

    Attributes:
        mean: ``(L,)``.
        scale: ``(L, L)``, invertible.
    """

    mean: np.ndarray
    scale: np.ndarray

    def __post_init__(self) -> None:
        mean, scale = np.asarray(self.mean, dtype=np.float64), np.asarray(self.scale, dtype=np.float64)
        if mean.ndim != 1 or scale.shape != (len(mean), len(mean)):
            raise ValueError(f"mean must be (L,) and scale (L, L), got {mean.shape} and {scale.shape}")
        if not (np.isfinite(mean).all() and np.isfinite(scale).all()) or abs(np.linalg.det(scale)) == 0:
            raise ValueError("a latent prior's mean and scale must be finite and its scale invertible")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "scale", scale)

    @classmethod
    def standard(cls, latent_dim: int) -> LatentPrior:
        """``N(0, I)`` of ``latent_dim`` dims: ``z = u``."""
        return cls(np.zeros(latent_dim), np.eye(latent_dim))

    @classmethod
    def aggregate(cls, mu: torch.Tensor, log_var: torch.Tensor, dims: list[int]) -> LatentPrior:
        """The aggregate posterior of ``N >= 1`` trajectories' posteriors ``(mu, log_var)`` (each ``(N, L)``), matched
        in its first two moments: the mean of ``mu``, and the covariance ``Cov(mu) + E[diag exp(log_var)]``, whole on
        the active ``dims`` (Cholesky factor: the task's dims are correlated) and diagonal on the others (which
        carry no task), so ``q_phi`` on the active dims of ``u`` moves only the active dims of ``z``."""
        mu, var = mu.double().numpy(), log_var.double().exp().numpy()
        if len(mu) == 0:
            raise ValueError("the aggregate posterior needs at least 1 trajectory, got none")
        # the mixture's own moments: the means' population covariance (ddof 0) plus the mean posterior variance
        cov = np.cov(mu, rowvar=False, ddof=0).reshape(mu.shape[1], mu.shape[1]) + np.diag(var.mean(0))
        scale = np.diag(np.sqrt(np.diag(cov)))
        active = np.asarray(sorted(dims))
        scale[np.ix_(active, active)] = np.linalg.cholesky(cov[np.ix_(active, active)])
        return cls(mu.mean(0), scale)

    def __call__(self, u: np.ndarray) -> np.ndarray:
        """The latents ``z = mean + scale u`` of draws ``u`` ``(n, L)``, float32 (``u`` itself under ``N(0, I)``)."""
        if not self.mean.any() and np.array_equal(self.scale, np.eye(len(self.mean))):
            return np.asarray(u, dtype=np.float32)
        return (self.mean + np.asarray(u, dtype=np.float64) @ self.scale.T).astype(np.float32)

    def state(self) -> dict[str, Any]:
        """JSON-safe: ``{"mean": [...], "scale": [[...], ...]}``."""
        return {"mean": self.mean.tolist(), "scale": self.scale.tolist()}


def _sample(mu: torch.Tensor, log_var: torch.Tensor) -> torch.Tensor:
    return mu + torch.exp(0.5 * log_var) * torch.randn_like(mu)


def mean_rewarded_state(states: torch.Tensor, rewards: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``h_bar = sum_t r_t s_t / sum_t r_t`` (appendix A.1): the mean of the states that earned a reward.

    Args:
        states: ``(B, T, d)``.
        rewards: ``(B, T)``, 0/1.

    Returns:
        ``(h_bar (B, d), rewarded (B,) bool)``; ``h_bar`` is 0 for trajectories without any reward.
    """
    total = rewards.sum(dim=1)
    rewarded = total > 0
    h_bar = (rewards.unsqueeze(-1) * states).sum(dim=1) / total.clamp_min(1e-8).unsqueeze(-1)
    return h_bar, rewarded


class StructuredRewardVAE(nn.Module):
    """Appendix A.1: encoder ``q_psi(z | h_bar)``, latent decoder ``h_hat = r^h_omega(z)`` and the reward predictor
    ``r^rew(s, h_hat) = exp(-||M * (s - h_hat) / scale||^2 / sigma^2)`` with a learned ``sigma``.

    Args:
        state_dim: dimension ``d`` of the states whose rewarded mean is encoded (PointNav: the 2-D position).
        latent_dim: dimension of ``z`` (Table 3: 16).
        hidden: hidden layers of the encoder and the decoder (Table 3: 256, 256, 256).
        mask: ``M``, shape ``(d,)`` (default all ones).
        init_log_sigma: initial ``log sigma`` (Table 3: -5, far below PointNav's 0.2 goal radius: the predicted
            reward stays 0, docs/measurements.md#reward-vae-init-log-sigma); pass one that suits your state scale.

    Inside, the model works with ``(s - offset) / scale`` (buffers; 0 and 1, the states as given, until
    :meth:`standardise` sets them): the encoder reads ``(h_bar - offset) / scale``, the decoder's output is mapped
    back by ``h_hat = scale * r^h_omega(z) + offset``, and ``sigma`` and eq. 11's reconstruction term are in units
    of ``scale``. Every method takes and returns states in the env's own units.
    """

    def __init__(
        self,
        state_dim: int = 2,
        latent_dim: int = 16,
        hidden: tuple[int, ...] = (256, 256, 256),
        mask: torch.Tensor | None = None,
        init_log_sigma: float = -5.0,
    ) -> None:
        super().__init__()
        self.latent_dim = latent_dim
        self.encoder = mlp([state_dim, *hidden, 2 * latent_dim])
        self.decoder = mlp([latent_dim, *hidden, state_dim])
        self.log_sigma = nn.Parameter(torch.tensor(float(init_log_sigma)))
        mask = torch.ones(state_dim) if mask is None else torch.as_tensor(mask, dtype=torch.float32)
        if mask.shape != (state_dim,):
            raise ValueError(f"mask must have shape ({state_dim},), got {tuple(mask.shape)}")
        self.register_buffer("mask", mask)
        self.register_buffer("offset", torch.zeros(state_dim))
        self.register_buffer("scale", torch.ones(()))

    def standardise(self, h_bar: torch.Tensor) -> None:
        """Measure the reward space from the rewarded means ``h_bar`` ``(B, d)`` of the train trajectories:
        ``offset`` their mean, ``scale`` the root mean square over dims of their standard deviations, one number
        so that the reward kernel stays isotropic. Eq. 11 adds the reconstruction error in the state's units
        squared to a KL in nats: where the train targets spread over centimetres (ObjectLoc's metres), the KL
        outweighs it and ``q_psi`` stops reading ``h_bar``; in units of their spread the reconstruction weighs the
        same whatever the env's units. Call before training."""
        if h_bar.ndim != 2 or h_bar.shape[1] != len(self.offset) or len(h_bar) < 2:
            raise ValueError(f"h_bar must have shape (B >= 2, {len(self.offset)}), got {tuple(h_bar.shape)}")
        self.offset.copy_(h_bar.mean(0))
        self.scale.copy_(h_bar.var(0).mean().sqrt().clamp_min(1e-6))

    def encode(self, h_bar: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mu, log_var)`` of ``q_psi(z | h_bar)``, each ``(B, latent_dim)``."""
        mu, log_var = self.encoder((h_bar - self.offset) / self.scale).chunk(2, dim=-1)
        return mu, log_var.clamp(-10.0, 5.0)

    def posterior(self, states: torch.Tensor, rewards: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mu, log_var)`` of :meth:`loss`'s inputs that earned a reward, each ``(B', latent_dim)``."""
        h_bar, rewarded = mean_rewarded_state(states, rewards)
        return self.encode(h_bar[rewarded])

    def posterior_mean(self, states: torch.Tensor, rewards: torch.Tensor) -> torch.Tensor:
        """``E[z | trajectory]`` of :meth:`loss`'s inputs that earned a reward, ``(B', latent_dim)``."""
        return self.posterior(states, rewards)[0]

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """``h_hat = scale * r^h_omega(z) + offset``, ``(..., d)``, in the states' units."""
        return self.decoder(z) * self.scale + self.offset

    def reward(self, states: torch.Tensor, h_hat: torch.Tensor) -> torch.Tensor:
        """``exp(-||M * (s - h_hat) / scale||^2 / sigma^2)`` for states ``(..., T, d)`` and ``h_hat`` ``(..., d)``."""
        diff = self.mask * (states - h_hat.unsqueeze(-2)) / self.scale
        return torch.exp(-(diff**2).sum(-1) / torch.exp(2 * self.log_sigma))

    def latent_reward(self, states: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """The imagined task ``z``'s reward at ``states``: ``r^rew(s, r^h_omega(z))`` for ``(B, d)`` and ``(B, L)``,
        shape ``(B,)``."""
        return self.reward(states.unsqueeze(-2), self.decode(z)).squeeze(-1)

    def latent_goal(self, z: torch.Tensor) -> torch.Tensor:
        """The rewarded state ``h_hat = r^h_omega(z)`` an imagined task ``z`` stands for, ``(B, d)``."""
        return self.decode(z)

    def goal_reward(self, states: torch.Tensor, goals: torch.Tensor) -> torch.Tensor:
        """``r^rew(s, h_hat)`` for ``(B, d)`` states and their tasks' decoded goals ``(B, d)``, shape ``(B,)``:
        :meth:`latent_reward` without decoding ``z`` again (imagined envs decode once per meta-episode)."""
        return self.reward(states.unsqueeze(-2), goals).squeeze(-1)

    def loss(self, states: torch.Tensor, rewards: torch.Tensor) -> dict[str, torch.Tensor]:
        """Eq. 11 on a batch of trajectories that earned a reward: ``||(h_bar - h_hat) / scale||^2 +
        sum_t (r^rew(s_t, h_hat) - r_t)^2 + KL(q_psi(z | h_bar) || N(0, I))``, averaged over trajectories.

        Args:
            states: ``(B, T, d)``.
            rewards: ``(B, T)``, 0/1; trajectories without a reward carry no ``h_bar`` and are left out.
        """
        h_bar, rewarded = mean_rewarded_state(states, rewards)
        if not rewarded.any():
            raise ValueError("loss needs at least one trajectory with a reward (h_bar is undefined without one)")
        states, rewards, h_bar = states[rewarded], rewards[rewarded], h_bar[rewarded]
        mu, log_var = self.encode(h_bar)
        h_hat = self.decode(_sample(mu, log_var))
        reconstruction = (((h_bar - h_hat) / self.scale) ** 2).sum(-1).mean()
        reward = ((self.reward(states, h_hat) - rewards) ** 2).sum(-1).mean()
        kl = gaussian_kl(mu, log_var).mean()
        return {"loss": reconstruction + reward + kl, "reconstruction": reconstruction, "reward": reward, "kl": kl}


class StructuredDynamicsVAE(nn.Module):
    """Appendix A.2: ``s' = p_dyn(s, a) + W z`` with ``z ~ q_psi(z | (s_t, a_t)_t)`` (a GRU encoder).

    Args:
        state_dim, action_dim: dimensions of ``s`` and ``a``.
        latent_dim: dimension of ``z`` (Table 3: 16).
        hidden: hidden layers of ``p_dyn`` (Table 3: 256, 256, 256); the GRU has ``hidden[0]`` units.
        noise_std: the squared error is divided by ``2 noise_std^2`` (a Gaussian likelihood); the default
            ``1/sqrt(2)`` is eq. 12 as printed, under which the posterior collapses on WindNav's small winds
            (docs/measurements.md#dynamics-vae-noise-std).
    """

    def __init__(
        self,
        state_dim: int = 2,
        action_dim: int = 2,
        latent_dim: int = 16,
        hidden: tuple[int, ...] = (256, 256, 256),
        noise_std: float = 2**-0.5,
    ) -> None:
        super().__init__()
        if not noise_std > 0:
            raise ValueError(f"noise_std must be > 0, got {noise_std!r}")
        self.latent_dim, self.noise_std = latent_dim, float(noise_std)
        self.encoder = _TrajectoryEncoder(state_dim + action_dim, latent_dim, hidden[0])
        self.dynamics = mlp([state_dim + action_dim, *hidden, state_dim])  # p_dyn_omega(s, a)
        self.W = nn.Linear(latent_dim, state_dim, bias=False)  # W_omega

    def encode(self, states: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mu, log_var)`` of ``q_psi(z | (s_t, a_t)_{t=1..T})`` for ``(B, T, d)`` and ``(B, T, A)``."""
        return self.encoder(torch.cat([states, actions], dim=-1))

    def posterior(self, states: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mu, log_var)`` of :meth:`loss`'s inputs, each ``(B, latent_dim)``."""
        return self.encode(states, actions)

    def posterior_mean(self, states: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``E[z | trajectory]`` of :meth:`loss`'s inputs, ``(B, latent_dim)``."""
        return self.posterior(states, actions)[0]

    def predict(self, states: torch.Tensor, actions: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Next states ``p_dyn(s, a) + W z``, ``(B, T, d)``, for a latent ``z`` of shape ``(B, latent_dim)``."""
        return self.dynamics(torch.cat([states, actions], dim=-1)) + self.W(z).unsqueeze(-2)

    def loss(self, states: torch.Tensor, actions: torch.Tensor) -> dict[str, torch.Tensor]:
        """Eq. 12: ``sum_{t<T} ||p_dyn(s_t, a_t) + W z - s_{t+1}||^2 + KL(q_psi || N(0, I))``, mean over the batch.

        Args:
            states: ``(B, T, d)``; actions: ``(B, T, A)`` (``actions[:, t]`` taken in ``states[:, t]``).
        """
        mu, log_var = self.encode(states, actions)
        predicted = self.predict(states[:, :-1], actions[:, :-1], _sample(mu, log_var))
        dynamics = ((predicted - states[:, 1:]) ** 2).sum(-1).sum(-1).mean()
        kl = gaussian_kl(mu, log_var).mean()
        return {"loss": dynamics / (2 * self.noise_std**2) + kl, "dynamics": dynamics, "kl": kl}


class VanillaRewardVAE(nn.Module):
    """The unstructured reward model of the Fig. 8 ablation: ``z ~ q_psi(z | (s_t, r_t)_t)`` (a GRU encoder) and
    ``r_hat(s, z) = sigmoid(MLP([s, z]))``, trained on ``sum_t (r_hat - r_t)^2 + KL``."""

    def __init__(self, state_dim: int = 2, latent_dim: int = 16, hidden: tuple[int, ...] = (256, 256, 256)) -> None:
        super().__init__()
        self.latent_dim = latent_dim
        self.encoder = _TrajectoryEncoder(state_dim + 1, latent_dim, hidden[0])
        self.decoder = mlp([state_dim + latent_dim, *hidden, 1])

    def encode(self, states: torch.Tensor, rewards: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mu, log_var)`` of ``q_psi(z | (s_t, r_t)_t)`` for ``(B, T, d)`` and ``(B, T)``."""
        return self.encoder(torch.cat([states, rewards.unsqueeze(-1)], dim=-1))

    def posterior(self, states: torch.Tensor, rewards: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mu, log_var)`` of :meth:`loss`'s inputs, each ``(B, latent_dim)``."""
        return self.encode(states, rewards)

    def posterior_mean(self, states: torch.Tensor, rewards: torch.Tensor) -> torch.Tensor:
        """``E[z | trajectory]`` of :meth:`loss`'s inputs, ``(B, latent_dim)``."""
        return self.posterior(states, rewards)[0]

    def reward(self, states: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """``r_hat(s, z)`` for states ``(B, T, d)`` and ``z`` ``(B, latent_dim)``, shape ``(B, T)``."""
        z = z.unsqueeze(-2).expand(*states.shape[:-1], z.shape[-1])
        return torch.sigmoid(self.decoder(torch.cat([states, z], dim=-1))).squeeze(-1)

    def latent_reward(self, states: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """``r_hat(s, z)`` for ``(B, d)`` states and ``(B, L)`` latents, shape ``(B,)``."""
        return self.reward(states.unsqueeze(-2), z).squeeze(-1)

    def loss(self, states: torch.Tensor, rewards: torch.Tensor) -> dict[str, torch.Tensor]:
        """``sum_t (r_hat(s_t, z) - r_t)^2 + KL(q_psi || N(0, I))``, mean over the batch."""
        mu, log_var = self.encode(states, rewards)
        reward = ((self.reward(states, _sample(mu, log_var)) - rewards) ** 2).sum(-1).mean()
        kl = gaussian_kl(mu, log_var).mean()
        return {"loss": reward + kl, "reward": reward, "kl": kl}
