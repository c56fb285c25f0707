"""DiAMetR (Adapt-RS), appendix I: family members of different support, trained one after another.

One idea under three names: the ``rejection_sampling`` switch (``train_family``, ``--rejection-sampling``,
``run.json``), the ``-rs`` suffix of its family directories and records' methods (:data:`SUFFIX`), and the
paper's "Adapt-RS". Member ``i`` changes Algorithm 3 in two places:

1. step 7: its imagined tasks are ``z ~ q_phi`` kept only where ``log q^{i-1}(z) <= beta``, ``q^{i-1}`` its
   predecessor's final adversary (:class:`RejectionSampler`), so it needs that member finished first
   (:func:`previous_q_phi`, the sequencing rule);
2. steps 8-9: ``KL(p_train || q_phi)`` is kept in ``(eps_{i-1}, eps_i)`` by a second multiplier ``lambda_2``
   (:class:`diametr.adversary.GaussianAdversary`'s ``lower_epsilon`` and ``lam_lower``: it is a term of the PPO
   loss, which stays in one place).

It is built for the reward-shift out-of-support suites (:func:`applies_to`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

import shiftbench
from diametr.adversary import GaussianAdversary

__all__ = ["APPLIES_TO", "SUFFIX", "RejectionSampler", "applies_to", "previous_q_phi", "rs_logs", "suffix"]

#: What Adapt-RS adds to a family's directory tag (``diametr-rs-SUITE-seedN``) and to its records' method names
#: (``diametr-adapt-rs``: appendix I's DiAMetR (Adapt-RS)).
SUFFIX = "-rs"
#: The suites Adapt-RS is built for, in words (for refusals).
APPLIES_TO = "reward-shift OOS suites"


def applies_to(suite: str) -> bool:
    """Whether Adapt-RS applies to ``suite``: out of support, where tasks differ in reward (appendix I's
    rejection sampling is over a reward model's latent)."""
    s = shiftbench.suite(suite)
    return s.support != "IS" and s.family.shifts != "dynamics"


def suffix(rejection_sampling: bool) -> str:
    """:data:`SUFFIX` for an Adapt-RS family, ``""`` otherwise."""
    return SUFFIX if rejection_sampling else ""


def previous_q_phi(
    previous_epsilon: float, latent_dim: int, finished_q: Callable[[float], dict[str, Any] | None]
) -> dict[str, Any] | None:
    """``q^{i-1}`` for the member after ``previous_epsilon``, or ``None`` while that member still trains.

    After the epsilon = 0 member (RL2 on ``p_train``) it is the prior ``N(0, I)``: nothing is needed from that
    member, so the first member after it trains beside it. Otherwise it is the predecessor's final ``q_phi``
    (``{"mu", "sigma", ...}``, each ``(latent_dim,)``), which ``finished_q(previous_epsilon)`` returns once that
    member has finished.
    """
    if previous_epsilon == 0:
        return {"mu": [0.0] * latent_dim, "sigma": [1.0] * latent_dim}
    return finished_q(previous_epsilon)


class RejectionSampler:
    """Adapt-RS's step 7 (appendix I): ``z ~ q_phi`` kept only where ``log q^{i-1}(z) <= beta``, with ``q^{i-1}`` the
    previous member's adversary, so member ``i`` trains on tasks its predecessor did not cover.

    Draws rounds of ``n`` from ``adversary`` until ``n`` are kept or ``max_rounds`` have been drawn; then the
    draws with the lowest ``log q^{i-1}`` fill the rest (the nearest to the condition), and :attr:`acceptance`
    (the share of draws that met it, over this sampler's life) says how often that happened.

    Args:
        adversary: this member's ``q_phi``.
        previous: ``{"mu": [...], "sigma": [...]}`` of ``q^{i-1}`` (the prior ``N(0, I)`` for the member after RL2).
        beta: the log-density threshold (the paper's -45).
    """

    def __init__(self, adversary: GaussianAdversary, previous: dict, beta: float, max_rounds: int = 20) -> None:
        mu, sigma = np.asarray(previous["mu"], dtype=np.float64), np.asarray(previous["sigma"], dtype=np.float64)
        if mu.shape != (adversary.latent_dim,) or sigma.shape != mu.shape or not (sigma > 0).all():
            raise ValueError(f"previous must hold mu and sigma > 0 of shape ({adversary.latent_dim},)")
        if not np.isfinite(beta):
            raise ValueError(f"beta must be finite, got {beta!r}")
        self.adversary, self.beta, self.max_rounds = adversary, float(beta), int(max_rounds)
        self._mu, self._sigma = mu, sigma
        self.drawn = self.accepted = 0

    def previous_log_prob(self, z: np.ndarray) -> np.ndarray:
        """``log q^{i-1}(z)`` of ``(n, L)`` latents, ``(n,)``."""
        u = (z - self._mu) / self._sigma
        return -0.5 * (u**2).sum(1) - np.log(self._sigma).sum() - 0.5 * len(self._mu) * np.log(2 * np.pi)

    @property
    def acceptance(self) -> float:
        return self.accepted / self.drawn if self.drawn else float("nan")

    def __call__(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` latents, ``(n, L)`` float32 (a sampler of :mod:`diametr.imagined`)."""
        kept, pool = [], []
        for _ in range(self.max_rounds):
            z = self.adversary.sample(n, rng)
            ok = self.previous_log_prob(z) <= self.beta
            self.drawn, self.accepted = self.drawn + n, self.accepted + int(ok.sum())
            kept.append(z[ok])
            pool.append(z[~ok])
            if sum(len(k) for k in kept) >= n:
                return np.concatenate(kept)[:n]
        kept, rest = np.concatenate(kept), np.concatenate(pool)
        fill = rest[np.argsort(self.previous_log_prob(rest))[: n - len(kept)]]
        return np.concatenate([kept, fill]).astype(np.float32)


def rs_logs(adversary: GaussianAdversary, sampler: RejectionSampler) -> dict[str, float]:
    """What an Adapt-RS member logs each iteration besides the plain member's: ``lambda_2`` and the sampler's
    acceptance so far."""
    return {"adversary/lambda_lower": adversary.lam_lower, "adversary/rs_acceptance": sampler.acceptance}
