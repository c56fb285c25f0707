"""The adversarial task distributions and their multiplier (Algorithm 3, steps 8-9; appendix L, Table 4).

Two parameterisations of ``q_phi``, one update:

- out of support (appendix A, eq. 10): :class:`GaussianAdversary`, ``q_phi(z) = N(mu, sigma^2 I)`` (or a
  per-dim ``sigma``) over the task model's active latent dims, ``KL(p_train(z) || q_phi(z))`` in closed form with
  ``p_train = N(0, I)``;
- in support (appendix B, eq. 13): :class:`ReweightingAdversary`, ``q_phi(T_i) = w_i / sum_j w_j`` over the
  ``n`` empirical train tasks (``w = exp(logits)``), ``KL(p_train || q_phi) = -log n - (1/n) sum_i log q_i`` with
  ``p_train`` uniform over them.

Both are updated by PPO (REINFORCE with a trust region) to lower the meta-policy's return on the tasks they
sample, plus ``lambda`` times the KL; ``lambda`` is the Lagrange multiplier of ``KL <= epsilon`` and follows
``lambda <- max(0, lambda + alpha (KL - epsilon))`` (step 9). The Adapt-RS variant (appendix I,
:mod:`diametr.rejection`) adds the lower bound ``KL >= lower_epsilon`` (the previous member's epsilon) with a second
multiplier ``lambda_2``, here because it is a term of the same PPO loss. It enters the loss as
``lambda_2 max(0, lower_epsilon - KL)``, not the plain Lagrangian term ``-lambda_2 KL``: that term is unbounded
below (the KL grows without limit as sigma shrinks, and the multipliers run away); the hinge pushes only while the
lower bound is violated.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import torch

from shiftbench.envs.base import flag, positive, positive_int

__all__ = ["AdversaryConfig", "GaussianAdversary", "ReweightingAdversary", "kl_from_prior"]


def kl_from_prior(mu: torch.Tensor, log_sigma: torch.Tensor) -> torch.Tensor:
    """``KL(N(0, I) || N(mu, diag exp(log_sigma)^2))`` in nats:
    ``sum_j [log sigma_j + (1 + mu_j^2) / (2 sigma_j^2) - 1/2]``."""
    return (log_sigma + (1.0 + mu**2) / (2.0 * torch.exp(2.0 * log_sigma)) - 0.5).sum()


@dataclass(frozen=True)
class AdversaryConfig:
    """Hyperparameters of ``q_phi`` and ``lambda`` (Table 4: 10 PPO epochs, 3 iterations per meta-RL iteration,
    100 trajectories each)."""

    iterations: int = 3  # PPO iterations per meta-RL iteration
    trajectories: int = 100  # imagined meta-episodes per PPO iteration
    epochs: int = 10
    lr: float = 0.02  # Adam on (mu, log sigma)
    clip: float = 0.2
    init_lambda: float = 1.0
    lambda_lr: float = 1.0  # alpha of step 9, per unit of KL excess (nats)
    #: rho of an augmented-Lagrangian term: the PPO loss's KL term becomes
    #: ``(max(0, lambda + rho (KL - epsilon))^2 - lambda^2) / (2 rho)``, whose gradient is the multiplier
    #: ``max(0, lambda + rho (KL - epsilon))`` at the current KL, so an overshoot is pushed back within the
    #: iteration rather than one step 9 later. ``lambda`` itself still follows step 9 with ``lambda_lr`` (the
    #: method of multipliers would step it by rho). 0 (the default) is the paper's plain ``lambda KL``: a penalty
    #: holds the KL at its bound, but members held there are less robust (docs/measurements.md#adversary-penalty).
    penalty: float = 0.0
    min_log_sigma: float = -3.0
    #: out of support: one sigma shared by the moved latent dims (``N(mu, sigma^2 I)``) instead of one per dim
    isotropic: bool = True
    #: out of support: ``q_phi``'s mean moves (eq. 10's ``N(mu, sigma)``, the default); ``False`` keeps it at the
    #: prior's 0, so the KL budget only widens ``q_phi``, in every direction at once: members chase no direction
    #: (docs/measurements.md#q-phi-direction measures how direction-bound the default's members are)
    learn_mean: bool = True

    def __post_init__(self) -> None:
        for name in ("iterations", "trajectories", "epochs"):
            positive_int(f"adversary {name}", getattr(self, name))
        for name in ("lr", "clip"):
            positive(f"adversary {name}", getattr(self, name))
        for name in ("init_lambda", "lambda_lr", "penalty"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value) or value < 0:
                raise ValueError(f"adversary {name} must be a finite number >= 0, got {value!r}")
        for name in ("isotropic", "learn_mean"):
            flag(f"adversary {name}", getattr(self, name))


class _PPOAdversary:
    """What both adversaries share: the PPO update of step 8, the multiplier of step 9 and the state.

    A subclass sets ``self.params`` (the leaf tensors of ``phi``) and defines :meth:`sample`, :meth:`log_prob`
    and :meth:`_kl` (a differentiable tensor).
    """

    params: list[torch.Tensor]

    def __init__(self, epsilon: float, config: AdversaryConfig, lower_epsilon: float = 0.0) -> None:
        if not (np.isfinite(epsilon) and epsilon >= 0):
            raise ValueError(f"epsilon must be a finite number >= 0, got {epsilon!r}")
        if not (np.isfinite(lower_epsilon) and 0 <= lower_epsilon <= epsilon):
            raise ValueError(f"lower_epsilon must lie in [0, epsilon={epsilon}], got {lower_epsilon!r}")
        self.epsilon, self.lower_epsilon, self.config = float(epsilon), float(lower_epsilon), config
        self.optimizer = torch.optim.Adam(self.params, lr=config.lr)
        self.lam = float(config.init_lambda)
        self.lam_lower = 0.0  # lambda_2 of Adapt-RS (stays 0 while lower_epsilon = 0)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        raise NotImplementedError

    def log_prob(self, draws: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def _kl(self) -> torch.Tensor:
        raise NotImplementedError

    def _check(self, draws: torch.Tensor, returns: torch.Tensor) -> None:
        raise NotImplementedError

    def _project(self) -> None:
        """Keep ``phi`` where it is valid after a step (nothing by default)."""

    def kl(self) -> float:
        """``KL(p_train || q_phi)``, nats."""
        with torch.no_grad():
            return float(self._kl())

    def update(self, draws: np.ndarray, returns: np.ndarray) -> dict[str, float]:
        """One PPO iteration (step 8) on meta-episodes of tasks drawn from ``q_phi``: the draws (``(n, L)``
        latents or ``(n,)`` task indices) and their returns ``(n,)``.

        Minimises ``-E[min(ratio A, clip(ratio) A)] + lambda KL`` over ``epochs`` full-batch epochs, with
        ``A = -(R - mean R) / std R`` (the adversary gains where the policy's return is low).
        """
        draws, returns = self._as_draws(draws), torch.as_tensor(returns, dtype=torch.float32)
        self._check(draws, returns)
        advantage = -(returns - returns.mean()) / (returns.std() + 1e-8) if len(returns) > 1 else torch.zeros(1)
        with torch.no_grad():
            old = self.log_prob(draws)
        c = self.config.clip
        for _ in range(self.config.epochs):
            ratio = torch.exp(self.log_prob(draws) - old)
            surrogate = torch.min(ratio * advantage, ratio.clamp(1 - c, 1 + c) * advantage).mean()
            kl = self._kl()
            loss = -surrogate + self._kl_term(kl) + self.lam_lower * torch.relu(self.lower_epsilon - kl)
            self.optimizer.zero_grad()
            loss.backward()
            self.optimizer.step()
            with torch.no_grad():
                self._project()
        return {"adversary/kl": self.kl(), "adversary/return": float(returns.mean()), "adversary/lambda": self.lam}

    def _kl_term(self, kl: torch.Tensor) -> torch.Tensor:
        """The upper bound's term of the PPO loss: ``lambda KL``, or with ``penalty = rho > 0`` the augmented
        Lagrangian's ``(max(0, lambda + rho (KL - epsilon))^2 - lambda^2) / (2 rho)``."""
        rho = self.config.penalty
        if rho == 0:
            return self.lam * kl
        return (torch.relu(self.lam + rho * (kl - self.epsilon)) ** 2 - self.lam**2) / (2 * rho)

    def _as_draws(self, draws: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(draws, dtype=torch.float32)

    def update_lambda(self) -> float:
        """Step 9: ``lambda <- max(0, lambda + alpha (KL - epsilon))`` (and, with a lower bound, appendix I's
        ``lambda_2 <- max(0, lambda_2 + alpha (lower_epsilon - KL))``); returns the new ``lambda``."""
        kl = self.kl()
        self.lam = max(0.0, self.lam + self.config.lambda_lr * (kl - self.epsilon))
        if self.lower_epsilon > 0:
            self.lam_lower = max(0.0, self.lam_lower + self.config.lambda_lr * (self.lower_epsilon - kl))
        return self.lam

    def state_dict(self) -> dict[str, Any]:
        return {
            "epsilon": self.epsilon,
            "config": asdict(self.config),
            "params": [p.detach().clone() for p in self.params],
            "optimizer": self.optimizer.state_dict(),
            "lambda": self.lam,
            "lambda_lower": self.lam_lower,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        with torch.no_grad():
            for p, saved in zip(self.params, state["params"], strict=True):
                p.copy_(saved)
        self.optimizer.load_state_dict(state["optimizer"])
        self.lam, self.lam_lower = float(state["lambda"]), float(state["lambda_lower"])


class GaussianAdversary(_PPOAdversary):
    """``q_phi(z) = N(mu, diag sigma^2)`` (one shared ``sigma`` with ``config.isotropic``), starting at the prior
    ``N(0, I)`` (KL 0), with its multiplier.

    ``dims`` restricts ``q_phi`` to some latent dims (the task model's active ones): the others keep the prior
    ``N(0, 1)``, so they add nothing to the KL and cancel in the PPO ratio. With ``config.isotropic`` the moved
    dims share one ``sigma``: a per-dim ``sigma`` over every dim widens one axis of the plane, and the members learn
    to search that axis only (docs/measurements.md#isotropic-q-phi).

    Args:
        latent_dim: dimension of ``z``.
        epsilon: the KL budget of this member (Table 3's epsilons), nats.
        config: hyperparameters.
        lower_epsilon: Adapt-RS's lower bound on the KL (appendix I), nats; 0 for none.
        dims: the latent dims ``q_phi`` moves (default: all).
    """

    def __init__(
        self,
        latent_dim: int,
        epsilon: float,
        config: AdversaryConfig = AdversaryConfig(),
        lower_epsilon: float = 0.0,
        dims: Sequence[int] | None = None,
    ) -> None:
        self.latent_dim = latent_dim
        dims = list(range(latent_dim)) if dims is None else sorted({int(d) for d in dims})
        if not dims or dims[0] < 0 or dims[-1] >= latent_dim:
            raise ValueError(f"dims must be a non-empty set of latent dims in [0, {latent_dim}), got {dims!r}")
        self.dims = torch.tensor(dims, dtype=torch.long)
        self.mu = torch.zeros(len(dims), requires_grad=config.learn_mean)
        self.log_sigma = torch.zeros(1 if config.isotropic else len(dims), requires_grad=True)
        self.params = [self.mu, self.log_sigma] if config.learn_mean else [self.log_sigma]
        super().__init__(epsilon, config, lower_epsilon)

    def _log_sigma(self) -> torch.Tensor:
        """``log sigma`` of each moved dim, ``(len(dims),)``."""
        return self.log_sigma.expand(len(self.dims))

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` latents from ``q_phi``, ``(n, latent_dim)`` float32 (the prior's on the dims it does not move)."""
        z = rng.standard_normal((n, self.latent_dim))
        mu, sigma = self.mu.detach().numpy(), np.exp(self._log_sigma().detach().numpy())
        z[:, self.dims.numpy()] = mu + sigma * z[:, self.dims.numpy()]
        return z.astype(np.float32)

    def log_prob(self, z: torch.Tensor) -> torch.Tensor:
        """``log q_phi(z)`` of ``(n, latent_dim)`` latents, ``(n,)``, up to the prior's density on the other dims
        (the same for every ``phi``)."""
        dist = torch.distributions.Normal(self.mu, self._log_sigma().exp())
        return dist.log_prob(z[:, self.dims]).sum(-1)

    def _kl(self) -> torch.Tensor:
        return kl_from_prior(self.mu, self._log_sigma())

    def _check(self, z: torch.Tensor, returns: torch.Tensor) -> None:
        if z.ndim != 2 or z.shape[1] != self.latent_dim or returns.shape != (z.shape[0],):
            raise ValueError(
                f"z must be (n, {self.latent_dim}) and returns (n,), got {tuple(z.shape)}, {tuple(returns.shape)}"
            )

    def _project(self) -> None:
        self.log_sigma.clamp_(min=self.config.min_log_sigma)

    def summary(self) -> dict[str, list[float]]:
        """``q_phi`` for the family's metadata: ``mu`` and ``sigma`` of every latent dim (the prior's 0 and 1 on the
        dims it does not move), and the moved ``dims``."""
        mu, sigma = np.zeros(self.latent_dim), np.ones(self.latent_dim)
        mu[self.dims.numpy()] = self.mu.detach().numpy()
        sigma[self.dims.numpy()] = self._log_sigma().detach().exp().numpy()
        return {"mu": mu.tolist(), "sigma": sigma.tolist(), "dims": self.dims.tolist()}


class ReweightingAdversary(_PPOAdversary):
    """``q_phi(T_i) = softmax(logits)_i`` over ``n_tasks`` empirical train tasks (appendix B, eq. 13), starting
    uniform (KL 0), with its multiplier.

    Eq. 13 weights each train task's return by ``n w_T / sum_i w_i``; in expectation over uniformly drawn train
    tasks that is the return under ``q_phi``, which is what the member trains on: its copies play tasks drawn
    from ``q_phi`` (:class:`diametr.imagined.ReweightedNavVectorEnv`).

    Args:
        n_tasks: number of empirical train tasks (the paper's 200).
        epsilon: the KL budget of this member (Table 3's in-support epsilons), nats.
        config: hyperparameters.
    """

    def __init__(self, n_tasks: int, epsilon: float, config: AdversaryConfig = AdversaryConfig()) -> None:
        if not (isinstance(n_tasks, (int, np.integer)) and n_tasks >= 1):
            raise ValueError(f"n_tasks must be a positive integer, got {n_tasks!r}")
        self.n_tasks = int(n_tasks)
        self.logits = torch.zeros(self.n_tasks, requires_grad=True)
        self.params = [self.logits]
        super().__init__(epsilon, config)

    def probs(self) -> np.ndarray:
        """``q_phi`` over the train tasks, ``(n_tasks,)``, summing to 1."""
        with torch.no_grad():
            return torch.softmax(self.logits, 0).double().numpy()

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` task indices drawn from ``q_phi``, ``(n,)`` int64."""
        p = self.probs()
        return rng.choice(self.n_tasks, size=n, p=p / p.sum())

    def log_prob(self, index: torch.Tensor) -> torch.Tensor:
        """``log q_phi(T_index)`` of ``(n,)`` task indices, ``(n,)``."""
        return torch.log_softmax(self.logits, 0)[index]

    def _as_draws(self, draws: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(draws), dtype=torch.long)

    def _kl(self) -> torch.Tensor:
        return -math.log(self.n_tasks) - torch.log_softmax(self.logits, 0).mean()

    def _check(self, index: torch.Tensor, returns: torch.Tensor) -> None:
        if index.ndim != 1 or returns.shape != index.shape:
            raise ValueError(f"index and returns must both be (n,), got {tuple(index.shape)}, {tuple(returns.shape)}")
        if len(index) and (index.min() < 0 or index.max() >= self.n_tasks):
            raise ValueError(f"task indices must lie in [0, {self.n_tasks}), got {index.min()}..{index.max()}")

    def summary(self) -> dict[str, list[float]]:
        """``q_phi`` for the family's metadata: the weight of each train task."""
        return {"weights": self.probs().tolist()}
