"""One member of a DiAMetR family: Algorithm 3, steps 5-9, for one epsilon, trained in a worker process.

:func:`train_member` is the algorithm's iteration, top to bottom in one loop (step 7: meta-RL on ``q_phi``'s
tasks; step 8: the adversary's PPO; step 9: the multiplier). What surrounds it is set-up and bookkeeping, in the
helpers below it: the adversary of each variant (none at epsilon = 0, a reweighting in support, a Gaussian over
the task model's latent out of support, Adapt-RS's sampler), resume from the member's checkpoint or the warm start
from RL2, the envs, logs, checkpoints, and the snapshot kept at the end.
"""

from __future__ import annotations

import json
import pathlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from baselines.agent import Agent, rollout
from baselines.checkpoint import Interrupted, StopRequest, save_checkpoint
from baselines.learner import Learner, make_envs
from baselines.registry import make_learner
from baselines.rl2.ppo import PPOConfig
from baselines.rl2.recurrent_sac import SACConfig
from diametr.adversary import GaussianAdversary, ReweightingAdversary
from diametr.config import DiAMetRConfig
from diametr.family import (
    ACTOR,
    MEMBER,
    MEMBER_CHECKPOINT,
    TRAIN_TASKS,
    load_family_checkpoint,
    load_rl2_learner,
    member_dir,
)
from diametr.imagined import make_imagined_envs, make_reweighted_envs
from diametr.rejection import RejectionSampler, rs_logs
from diametr.task_fit import imagined_prior, load_task_model
from diametr.task_models import LatentPrior
from shiftbench.io import atomic_write
from shiftbench.provenance import start_session

__all__ = ["MemberJob", "imagined_returns", "train_member"]

#: Offsets of the seeds of step 8's probe envs and of the snapshot choice's envs from the member's seed, so that
#: they draw other tasks than the training envs (seeded ``member_seed + iteration``).
PROBE_SEED_OFFSET = 7919
SELECTION_SEED_OFFSET = 104_729


@dataclass(frozen=True)
class MemberJob:
    """Everything :func:`train_member` needs for one member (picklable: it crosses to a worker process).

    Attributes:
        family_dir: the family directory, its stages 1-2 on disk (the task model, or the train tasks).
        epsilon: the member's KL budget, ``KL(p_train || q_phi) <= epsilon``, nats (0: RL2 continued).
        suite: the suite's name.
        seed: the family's seed (the member's own is :attr:`member_seed`).
        rl2_run: the finished RL2 run every member warm-starts from.
        config: the family's hyperparameters.
        backbone: the RL2 run's backbone (:data:`baselines.learner.BACKBONES`), the member's learner.
        rl2: the RL2 run's hyperparameters of that backbone, without evaluation during training.
        in_support: the adversary reweights the empirical train tasks (appendix B) instead of moving a Gaussian
            over the task model's latent.
        checkpoint_every_s: seconds of work between two checkpoints.
        rejection_sampling: the family is Adapt-RS (appendix I, :mod:`diametr.rejection`).
        previous_epsilon: Adapt-RS, epsilon > 0: the predecessor's epsilon, the KL's lower bound (nats).
        previous_q: Adapt-RS, epsilon > 0: the predecessor's final ``q_phi``, ``{"mu", "sigma"}``.
    """

    family_dir: str
    epsilon: float
    suite: str
    seed: int
    rl2_run: str
    config: DiAMetRConfig
    backbone: str
    rl2: SACConfig | PPOConfig
    in_support: bool
    checkpoint_every_s: float
    rejection_sampling: bool = False
    previous_epsilon: float | None = None
    previous_q: dict[str, Any] | None = None

    @property
    def member_seed(self) -> int:
        """The seed of this member's learner and envs: ``1000 seed + 100 epsilon``."""
        return self.seed * 1000 + round(self.epsilon * 100)

    @property
    def adapt_rs(self) -> bool:
        """Appendix I's sampler and second multiplier apply: a member with epsilon > 0 of an Adapt-RS family."""
        return self.rejection_sampling and self.epsilon > 0


@dataclass
class _Training:
    """One member's training state, what the loop of :func:`train_member` reads and updates."""

    learner: Learner
    adversary: GaussianAdversary | ReweightingAdversary | None  # q_phi and lambda; None: q_phi = p_train
    model: torch.nn.Module | None  # out of support: the task model the imagined tasks come from
    prior: LatentPrior | None  # out of support: maps q_phi's draws to the task model's latents
    train_tasks: np.ndarray | None  # in support: the empirical train tasks q_phi reweights, (n, 2)
    trace: dict[str, list[float]]  # one value per iteration of each traced quantity
    iteration: int = 0
    snapshots: list[tuple[int, dict]] = field(default_factory=list)  # (iteration, policy state), the last ones
    sampler: Callable[[int, np.random.Generator], np.ndarray] | None = None  # what step 7's q_phi copies draw
    probe: gym.vector.VectorEnv | None = None  # step 8's meta-episodes, every copy drawing from q_phi
    imagined: np.ndarray | None = None  # (num_envs,) bool: the learner's copies that play q_phi's tasks


def train_member(job: MemberJob) -> dict[str, Any]:
    """Algorithm 3, steps 5-9, for one epsilon (runs in a worker process); returns the member's summary.

    epsilon = 0 has no adversary: it is RL2 (step 2) continued on the real train tasks for the members' budget.
    The member saved (``actor.json``) is the best of the policies after its last ``config.snapshots`` iterations,
    each scored on the same ``config.snapshot_tasks`` fresh meta-episodes of the member's own training
    distribution (:func:`_selection_env`): recurrent SAC can end in a trough it would climb out of.
    """
    config = job.config
    torch.set_num_threads(job.rl2.torch_threads)
    out = member_dir(job.family_dir, job.epsilon)
    out.mkdir(parents=True, exist_ok=True)
    run = _set_up(job, out / MEMBER_CHECKPOINT)
    learner, adversary = run.learner, run.adversary
    started = time.perf_counter()
    logger = _member_logger(out)
    saver = _Saver(out / MEMBER_CHECKPOINT, job.checkpoint_every_s, config.member_iterations)
    with StopRequest() as stop:
        while run.iteration < config.member_iterations:
            # step 7: meta-RL on q_phi's tasks (recurrent SAC on the learner's imagined, reweighted or real copies)
            logs = learner.train_iteration()
            if adversary is not None:
                # step 8: the adversary's PPO on q_phi, against the member's return plus lambda KL
                for _ in range(config.adversary.iterations):
                    draws, returns = imagined_returns(run.probe, learner.agent())
                    logs.update(adversary.update(draws, returns))
                # step 9: lambda <- max(0, lambda + alpha (KL - epsilon)) (Adapt-RS: and lambda_2)
                logs["adversary/lambda"] = adversary.update_lambda()
                _trace_adversary(run.trace, adversary, returns)
            run.iteration += 1
            _keep_snapshot(run, config)
            _log_iteration(logger, run, job, logs)
            done = run.iteration == config.member_iterations
            if stop.requested or done or saver.due():
                saver.save(run)
            if stop.requested and not done:
                logger.close()
                raise Interrupted(
                    f"member epsilon = {job.epsilon:g} stopped at iteration {run.iteration}, checkpoint saved"
                )
    logger.close()
    return _finish(job, run, out, started)


# ------------------------------------------------------------------------------------------------- set-up
def _set_up(job: MemberJob, checkpoint: pathlib.Path) -> _Training:
    """The learner and adversary, resumed from ``checkpoint`` or (step 5) warm-started from the RL2 policy, and
    their envs.

    The learner is built on the train split before the adversary and its task model, then given the member's
    envs (:meth:`~baselines.learner.Learner.set_envs`): that order fixes the torch RNG stream a member trains
    with, the same for every code version since the family format began.
    """
    rl2 = None if checkpoint.exists() else load_rl2_learner(job.rl2_run)  # loaded first: it sets torch's RNG
    learner = make_learner(job.backbone, job.suite, job.rl2, job.member_seed)
    adversary, model, prior, train_tasks = _adversary(job)
    run = _Training(learner, adversary, model, prior, train_tasks, _new_trace(adversary, job.adapt_rs))
    if rl2 is None:
        _resume(run, checkpoint)
    else:  # step 5: warm start from the RL2 policy (networks, temperature, optimisers; a fresh buffer)
        learner.warm_start(rl2)
        rl2.close()
    learner.set_envs(_member_envs(job, run))
    return run


def _adversary(job: MemberJob):
    """``(q_phi with its multiplier, task model, latent prior, train tasks)`` of the member's variant.

    epsilon = 0: none (``KL(p_train || q_phi) <= 0`` leaves ``q_phi = p_train``, the real train tasks, nothing to
    learn). In support: a reweighting of the empirical train tasks (eq. 13). Out of support: a Gaussian over the
    task model's latent (eq. 10) relative to ``config.imagined_prior`` (:func:`~diametr.task_fit.imagined_prior`),
    on its active dims with ``adversary_dims = "active"``; under Adapt-RS with the lower bound ``KL > eps_{i-1}``
    (appendix I).
    """
    config, family_dir = job.config, pathlib.Path(job.family_dir)
    if job.epsilon == 0:
        return None, None, None, None
    if job.in_support:
        train_tasks = np.load(family_dir / TRAIN_TASKS)
        return ReweightingAdversary(len(train_tasks), job.epsilon, config.adversary), None, None, train_tasks
    model, saved = load_task_model(family_dir)
    lower = job.previous_epsilon if job.adapt_rs else 0.0  # appendix I: KL in (eps_{i-1}, eps_i)
    dims = saved["active_dims"] if config.adversary_dims == "active" else None
    adversary = GaussianAdversary(config.latent_dim, job.epsilon, config.adversary, lower_epsilon=lower, dims=dims)
    return adversary, model, imagined_prior(saved), None


def _new_trace(adversary, adapt_rs: bool) -> dict[str, list[float]]:
    """The quantities traced per iteration (``member.json``): the training score; with an adversary its KL,
    lambda and the probe's mean return; under Adapt-RS lambda_2 and the sampler's acceptance."""
    trace: dict[str, list[float]] = {"train_return": []}
    if adversary is not None:
        trace.update({"kl": [], "lambda": [], "imagined_return": []})
    if adapt_rs:
        trace.update({"lambda_lower": [], "acceptance": []})
    return trace


def _resume(run: _Training, checkpoint: pathlib.Path) -> None:
    """Continue from the member's checkpoint: learner, adversary, traces, iteration and snapshots."""
    state = load_family_checkpoint(checkpoint)
    run.learner.load_state_dict(state["learner"])
    if run.adversary is not None:
        run.adversary.load_state_dict(state["adversary"])
    run.trace, run.iteration = state["trace"], int(state["iteration"])
    run.snapshots = [(int(i), actor) for i, actor in state["snapshots"]]


def _member_envs(job: MemberJob, run: _Training) -> gym.vector.VectorEnv:
    """Step 7's copies (the learner's envs, returned) and step 8's probe, seeded by the iteration they start at.

    epsilon = 0 plays the real train split and has no probe. In support every copy plays train tasks drawn from
    ``q_phi`` (eq. 13). Out of support ``config.imagined_fraction`` of the copies play imagined tasks
    ``z ~ q_phi`` (Adapt-RS: through its :class:`RejectionSampler`), the probe's all of them.
    """
    config, n, adversary = job.config, job.rl2.num_envs, run.adversary
    seed = job.member_seed + run.iteration
    if adversary is not None:
        adapt_rs = job.adapt_rs and not job.in_support  # appendix I, step 7: tasks q^{i-1} finds unlikely
        run.sampler = RejectionSampler(adversary, job.previous_q, config.rs_beta) if adapt_rs else adversary.sample
    envs = _training_envs(job, run, n, seed, run.learner.autoreset_mode)
    run.imagined = getattr(envs, "imagined", np.full(n, adversary is not None))
    if adversary is None:
        return envs
    probe_seed, n_probe = seed + PROBE_SEED_OFFSET, config.adversary.trajectories
    if job.in_support:
        run.probe = make_reweighted_envs(job.suite, n_probe, run.train_tasks, adversary.sample, seed=probe_seed)
    else:
        binary = config.binary_imagined_reward
        run.probe = make_imagined_envs(
            job.suite, n_probe, run.model, adversary.sample, 1.0, seed=probe_seed, binary_reward=binary, prior=run.prior
        )
    run.probe.reset(seed=seed)
    return envs


def _training_envs(job: MemberJob, run: _Training, n: int, seed: int, autoreset_mode: str = "NextStep"):
    """``n`` copies of the member's own training distribution, drawing through ``run.sampler``: the real train
    split (epsilon = 0), train tasks drawn from ``q_phi`` (in support), or the mix of imagined tasks and real train
    tasks that step 7 trains on (out of support)."""
    if run.sampler is None:
        return make_envs(job.suite, n, "train", autoreset_mode)
    if job.in_support:
        return make_reweighted_envs(
            job.suite, n, run.train_tasks, run.sampler, seed=seed, autoreset_mode=autoreset_mode
        )
    return make_imagined_envs(
        job.suite,
        n,
        run.model,
        run.sampler,
        job.config.imagined_fraction,
        seed=seed,
        binary_reward=job.config.binary_imagined_reward,
        autoreset_mode=autoreset_mode,
        prior=run.prior,
    )


# -------------------------------------------------------------------------------- per-iteration bookkeeping
def imagined_returns(env, agent: Agent) -> tuple[np.ndarray, np.ndarray]:
    """One meta-episode per copy of ``env`` (every copy drawing from ``q_phi``) with the deterministic ``agent``:
    the draws (latents ``(num_envs, L)`` or task indices ``(num_envs,)``) and the scores ``(num_envs,)``."""
    scores = _scores(env, agent)
    return env.draws.copy(), scores


def _trace_adversary(trace: dict[str, list[float]], adversary, returns: np.ndarray) -> None:
    trace["kl"].append(adversary.kl())
    trace["lambda"].append(adversary.lam)
    trace["imagined_return"].append(float(returns.mean()))


def _keep_snapshot(run: _Training, config: DiAMetRConfig) -> None:
    """Keep the policy after each of the last ``config.snapshots`` iterations, for :func:`_keep_best_snapshot`."""
    if run.iteration > config.member_iterations - config.snapshots:
        run.snapshots.append((run.iteration, run.learner.policy_state()))


def _log_iteration(logger, run: _Training, job: MemberJob, logs: dict[str, Any]) -> None:
    """Trace the iteration's score (and Adapt-RS's quantities) and write its log line (``logs/<session>/``)."""
    run.trace["train_return"].append(logs["rollout/score"])
    if job.adapt_rs:
        run.trace["lambda_lower"].append(run.adversary.lam_lower)
        run.trace["acceptance"].append(run.sampler.acceptance)
        logs.update(rs_logs(run.adversary, run.sampler))
    logs.update({"member/iteration": run.iteration, "member/imagined_copies": int(run.imagined.sum())})
    for key, value in logs.items():
        logger.record(key, value)
    logger.dump(run.iteration)


def _member_logger(out: pathlib.Path):
    """sb3's CSV and TensorBoard logger in ``out/logs/<n>`` (:func:`~shiftbench.provenance.start_session`: ``n``
    counts the sessions, a resume starts one, each with its provenance)."""
    from stable_baselines3.common.logger import configure

    return configure(str(start_session(out / "logs")), ["csv", "tensorboard"])


class _Saver:
    """The member's ``checkpoint.json``: learner, adversary, traces, iteration and snapshots, saved on request;
    :meth:`due` once ``every_s`` seconds of work have passed since the last save."""

    def __init__(self, path: pathlib.Path, every_s: float, total: int) -> None:
        self.path, self.every_s, self.total = path, every_s, total
        self.last = time.perf_counter()

    def due(self) -> bool:
        return time.perf_counter() - self.last >= self.every_s

    def save(self, run: _Training) -> None:
        state = {
            "learner": run.learner.state_dict(),
            "adversary": None if run.adversary is None else run.adversary.state_dict(),
            "trace": run.trace,
            "iteration": run.iteration,
            "snapshots": run.snapshots,
        }
        save_checkpoint(self.path, state, iteration=run.iteration, total=self.total)
        self.last = time.perf_counter()


# --------------------------------------------------------------------------------------- the member kept
def _finish(job: MemberJob, run: _Training, out: pathlib.Path, started: float) -> dict[str, Any]:
    """Close the envs, keep the best snapshot (``actor.json``) and write the member's summary (``member.json``)."""
    run.learner.close()
    if run.probe is not None:
        run.probe.close()
    seed = job.member_seed + SELECTION_SEED_OFFSET
    kept = _keep_best_snapshot(run.learner, run.snapshots, lambda: _selection_env(job, run, seed), seed)
    policy = {"actor": run.learner.policy_state(), "epsilon": job.epsilon}
    save_checkpoint(out / ACTOR, policy, epsilon=job.epsilon, backbone=job.backbone)
    adversary = run.adversary
    summary = {
        "epsilon": job.epsilon,
        "iterations": run.iteration,
        "kl": 0.0 if adversary is None else adversary.kl(),
        "lambda": None if adversary is None else adversary.lam,
        "q_phi": None if adversary is None else adversary.summary(),  # None: p_train itself
        "trace": run.trace,
        "snapshots": kept,
        "wall_s": time.perf_counter() - started,  # of this process's training (a resumed member: since it resumed)
    }
    atomic_write(out / MEMBER, lambda f: f.write(json.dumps(summary, indent=1).encode()))
    return summary


def _scores(env, agent: Agent, seed: int | None = None) -> np.ndarray:
    """One meta-episode per copy of ``env`` with ``agent``: the scores (eq. 14), ``(num_envs,)``."""
    obs, _ = env.reset(seed=seed)
    return rollout(agent, env, obs).scores


def _selection_env(job: MemberJob, run: _Training, seed: int):
    """``config.snapshot_tasks`` copies playing the member's own training distribution (:func:`_training_envs`,
    with its final ``q_phi``), for :func:`_keep_best_snapshot`."""
    return _training_envs(job, run, job.config.snapshot_tasks, seed)


def _keep_best_snapshot(learner: Learner, snapshots: list[tuple[int, dict]], make_env, seed: int) -> dict[str, Any]:
    """Load into ``learner`` the policy snapshot of largest mean score on one fixed set of meta-episodes.

    Every snapshot plays the same tasks (a fresh env from ``make_env()``, reset with ``seed``), so the scores are
    paired; ties go to the later iteration. With one snapshot nothing is played.

    Args:
        snapshots: ``(iteration, policy state)`` of the last iterations, oldest first.

    Returns:
        ``{"iterations", "scores" (mean per snapshot; empty when nothing was played), "kept", "tasks"}``.
    """
    if len(snapshots) == 1:
        learner.load_policy_state(snapshots[0][1])
        return {"iterations": [snapshots[0][0]], "scores": [], "kept": snapshots[0][0], "tasks": 0}
    means, tasks = [], 0
    for _, state in snapshots:
        learner.load_policy_state(state)
        env = make_env()
        try:
            scores = _scores(env, learner.agent(), seed=seed)
        finally:
            env.close()
        means.append(float(scores.mean()))
        tasks = len(scores)
    best = len(means) - 1 - int(np.argmax(means[::-1]))  # the latest of the best
    learner.load_policy_state(snapshots[best][1])
    return {"iterations": [i for i, _ in snapshots], "scores": means, "kept": snapshots[best][0], "tasks": tasks}
