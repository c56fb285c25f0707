"""The robust meta-policy family (Algorithm 3) for the navigation suites, as one artifact on disk.

Out of support (PointNav-OOS, appendix A.1) the adversary is a Gaussian over a learned reward model's latent;
in support (PointNav-IS, WindNav-IS; appendix B, eq. 13) it reweights a fixed set of empirical train tasks and
no task model is learned (stages 1-2 are then ``train_tasks.npy``).

Stages, each reused when a run resumes (``train_family(..., resume=True)``):

1. ``dataset.npz``: the meta-episodes of the epsilon = 0 (RL2) run's replay buffer (appendix L keeps
   1e6 / H trajectories; we keep ``dataset_episodes``): observations, actions, rewards, mask.
2. ``task_model.json``: the structured reward VAE of appendix A.1 (eq. 11; or the vanilla one of the Fig. 8
   ablation) trained on the dataset's rewarded meta-episodes, prior ``p_train(z) = N(0, I)``.
3. ``members/eps-<e>/``: one meta-policy per epsilon, each warm-started from the RL2 policy (networks,
   temperature, optimisers; a fresh replay buffer) and trained ``member_iterations`` more, so that every member
   has the same budget. epsilon = 0 (Algorithm 3's step 2, off-policy RL2 on ``p_train``) continues RL2 on the
   real train tasks: the only ``q_phi`` with ``KL(p_train || q_phi) <= 0`` is ``p_train``. Every other member
   follows Algorithm 3's loop: step 7, recurrent SAC on copies that play imagined tasks ``z ~ q_phi`` (learned
   reward paid 0/1 on the real dynamics, or learned dynamics; ``imagined_fraction`` below 1 mixes in copies
   that play real train tasks), or in support copies that play train tasks drawn from ``q_phi``; step 8, PPO on
   ``q_phi`` against the member's return plus ``lambda KL``; step 9, the multiplier. The member kept is the best
   of its last ``snapshots`` policies on fresh tasks of its own training distribution (``actor.json``).
   Checkpointed every two minutes of work (``checkpoint.json``: learner, adversary, traces, snapshots) and
   resumable; members train in ``workers`` processes.
4. ``family.json``, written last: suite, epsilons, per member the KL reached, the lambda and KL traces,
   ``q_phi`` and the snapshot kept; the RL2 run it came from; the budget and the code version.

Every ``.json`` above that holds tensors is a :mod:`baselines.checkpoint` manifest: the tensors are in a file
beside it named by its SHA-256, checked on load and read without unpickling code.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import math
import multiprocessing as mp
import os
import pathlib
import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch

import shiftbench
from baselines.agent import Agent
from baselines.checkpoint import (
    CheckpointError,
    Interrupted,
    StopRequest,
    ignore_sigint,
    load_checkpoint,
    save_checkpoint,
)
from baselines.rl2.networks import RecurrentActor
from baselines.rl2.recurrent_sac import RecurrentSAC, RL2Agent, SACConfig
from diametr.adversary import AdversaryConfig, GaussianAdversary, RejectionSampler, ReweightingAdversary
from diametr.config import DiAMetRConfig, check_epsilons, diametr_config
from diametr.imagined import make_imagined_envs, make_reweighted_envs
from diametr.task_models import StructuredDynamicsVAE, StructuredRewardVAE, VanillaRewardVAE, active_dims
from shiftbench.envs.base import positive_int
from shiftbench.io import FileFormatError, atomic_write, read_json, writable_dir

__all__ = [
    "FAMILY",
    "Family",
    "FamilyAgent",
    "FamilyBuild",
    "FamilyError",
    "extract_dataset",
    "load_family",
    "member_dir",
    "train_family",
    "train_task_model",
]

FAMILY = "family.json"
DATASET = "dataset.npz"
TASK_MODEL = "task_model.json"
MEMBER_CHECKPOINT = "checkpoint.json"
ACTOR = "actor.json"
TRAIN_TASKS = "train_tasks.npy"
STAGES = "stages.json"
TASK_MODELS = ("structured", "vanilla", "dynamics")
#: The task model of in-support families: none, the adversary reweights train tasks (appendix B).
REWEIGHTING = "reweighting"


class FamilyError(ValueError):
    """A family directory that cannot be trained into or loaded as asked; the message says which and why."""


def member_dir(family_dir: str | os.PathLike, epsilon: float) -> pathlib.Path:
    return pathlib.Path(family_dir) / "members" / f"eps-{epsilon:g}"


def _load(path: pathlib.Path) -> dict[str, Any]:
    """A checkpoint of the family's, its problems as a :class:`FamilyError` naming the file."""
    try:
        return load_checkpoint(path)
    except CheckpointError as e:
        raise FamilyError(str(e)) from None


def _rl2_learner(rl2_run: str | os.PathLike) -> RecurrentSAC:
    """The recurrent-SAC RL2 run the family starts from (checked finished by :class:`FamilyBuild`)."""
    from baselines.rl2.train import RunError, load_learner, load_run

    try:
        return load_learner(rl2_run, load_run(rl2_run))[0]
    except RunError as e:
        raise FamilyError(str(e)) from None


# --------------------------------------------------------------------------------------------- 1. dataset
def extract_dataset(rl2_run: str | os.PathLike, path: str | os.PathLike, max_episodes: int) -> dict[str, np.ndarray]:
    """Stage 1: the RL2 run's replay buffer (the newest ``max_episodes`` meta-episodes) saved to ``path`` (npz).

    Returns:
        ``obs (N, T+1, meta_obs_dim)``, ``actions (N, T, A)``, ``rewards (N, T)``, ``mask (N, T)``.
    """
    learner = _rl2_learner(rl2_run)
    learner.envs.close()
    newest = learner.buffer.newest(max_episodes)
    data = {name: newest[name] for name in ("obs", "actions", "rewards", "mask")}
    atomic_write(pathlib.Path(path), lambda f: np.savez_compressed(f, **data))
    return data


# ------------------------------------------------------------------------------------------ 2. task model
def _state_dim(suite: str) -> int:
    return shiftbench.suite(suite).family.obs_dim


def task_models_of(suite: str) -> tuple[str, ...]:
    """The task models an out-of-support family of ``suite`` can learn, the default first: the structured
    reward VAE (A.1) or its vanilla ablation where tasks differ in reward, the dynamics VAE (A.2) where they
    differ in dynamics."""
    return ("dynamics",) if shiftbench.suite(suite).family.shifts == "dynamics" else ("structured", "vanilla")


def resolve_variant(suite: str, task_model: str | None, rejection_sampling: bool = False) -> str:
    """The task model a family of ``suite`` learns (``None``: the suite's default), checked with the Adapt-RS
    switch; a :class:`FamilyError` names what does not apply (cheap: ``shiftbench reproduce`` calls it first)."""
    s = shiftbench.suite(suite)
    if s.family.physics_entry_point is None:
        raise FamilyError(
            f"DiAMetR families are built for the suites with a native vector env (PointNav, WindNav; OOS and IS); "
            f"{s.name} has none to train members on yet"
        )
    if rejection_sampling and (s.support == "IS" or s.family.shifts == "dynamics"):
        raise FamilyError(
            f"Adapt-RS (rejection sampling, appendix I) is built for reward-shift OOS suites; not {s.name}"
        )
    if s.support == "IS":
        if task_model not in (None, REWEIGHTING):
            raise FamilyError(
                f"{s.name} is an in-support suite: its adversary reweights train tasks and learns no task model "
                f"(appendix B), so task model {task_model!r} does not apply"
            )
        return REWEIGHTING
    if task_model is None:
        return task_models_of(s.name)[0]
    if task_model not in task_models_of(s.name):
        raise FamilyError(
            f"task model for {s.name} must be one of {', '.join(task_models_of(s.name))}, got {task_model!r}"
        )
    return task_model


def make_task_model(
    kind: str, suite: str, config: DiAMetRConfig
) -> StructuredRewardVAE | VanillaRewardVAE | StructuredDynamicsVAE:
    if kind == "dynamics":
        family = shiftbench.suite(suite).family
        return StructuredDynamicsVAE(
            family.obs_dim, family.action_dim, config.latent_dim, config.vae_hidden, config.dynamics_noise_std
        )
    if kind == "structured":
        return StructuredRewardVAE(
            _state_dim(suite), config.latent_dim, config.vae_hidden, init_log_sigma=config.init_log_sigma
        )
    if kind == "vanilla":
        return VanillaRewardVAE(_state_dim(suite), config.latent_dim, config.vae_hidden)
    raise FamilyError(f"task model must be one of {', '.join(TASK_MODELS)}, got {kind!r}")


def train_task_model(
    data: dict[str, np.ndarray], suite: str, config: DiAMetRConfig, kind: str = "structured", seed: int = 0
) -> tuple[torch.nn.Module, list[float]]:
    """Stage 2: fit the task model to the dataset's meta-episodes (eq. 11 for ``structured``, eq. 12 for
    ``dynamics``).

    A reward model sees the observations after each step (``obs[:, 1:, :obs_dim]``, where the reward was earned)
    and the rewards; the dynamics model sees every state ``obs[:, :, :obs_dim]`` ``(N, T+1, d)`` and the action
    taken in it (the last state's is a zero pad that no transition uses). Its suites have one inner episode per
    meta-episode, so no transition crosses an inner reset.

    Returns:
        The trained model (eval mode), its loss every 50 steps, and its active latent dims
        (:func:`diametr.task_models.active_dims`, over up to 4,096 of the dataset's trajectories).
    """
    torch.manual_seed(seed)
    d = _state_dim(suite)
    if kind == "dynamics":
        if shiftbench.suite(suite).family.k != 1:
            raise FamilyError(f"the dynamics VAE needs one inner episode per meta-episode; {suite} has more")
        full = data["mask"].all(1)  # whole trajectories only
        states = torch.from_numpy(np.ascontiguousarray(data["obs"][full, :, :d]))
        actions = torch.from_numpy(data["actions"][full])
        inputs = (states, torch.cat([actions, torch.zeros_like(actions[:, :1])], dim=1))
    else:
        states = torch.from_numpy(np.ascontiguousarray(data["obs"][:, 1:, :d]))
        rewards = torch.from_numpy(data["rewards"] * data["mask"])
        if kind == "structured":  # eq. 11 needs a rewarded state; meta-episodes without a reward carry no h_bar
            keep = rewards.sum(1) > 0
            states, rewards = states[keep], rewards[keep]
        inputs = (states, rewards)
    if len(states) == 0:
        raise FamilyError(
            f"the RL2 dataset holds no meta-episode the {kind} task model can learn from (none rewarded, or none "
            "whole): it cannot be fitted"
        )
    model = make_task_model(kind, suite, config)
    opt = torch.optim.Adam(model.parameters(), lr=config.vae_lr)
    gen = torch.Generator().manual_seed(seed)
    losses = []
    for step in range(config.vae_steps):
        idx = torch.randint(len(states), (min(config.vae_batch, len(states)),), generator=gen)
        loss = model.loss(*(x[idx] for x in inputs))["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % 50 == 0 or step == config.vae_steps - 1:
            losses.append(float(loss.detach()))
    model.eval()
    with torch.no_grad():
        dims = active_dims(model.posterior_mean(*(x[:4096] for x in inputs)))
    return model, losses, dims


# -------------------------------------------------------------------------------------------- 3. members
def _scores(env, actor: RecurrentActor, seed: int | None = None) -> np.ndarray:
    """One meta-episode per copy of ``env`` with the deterministic policy: the scores (eq. 14), ``(num_envs,)``."""
    agent = RL2Agent(actor, deterministic=True)
    obs, _ = env.reset(seed=seed)
    agent.reset(env.num_envs)
    scores, done = np.zeros(env.num_envs), np.zeros(env.num_envs, dtype=bool)
    while not done.all():
        obs, _, terminated, truncated, info = env.step(agent.act(obs))
        finished = (terminated | truncated) & ~done
        scores[finished] = info["score"][finished]
        done |= finished
    return scores


def _imagined_returns(env, actor: RecurrentActor) -> tuple[np.ndarray, np.ndarray]:
    """One meta-episode per copy of ``env`` (every copy drawing from ``q_phi``) with the deterministic policy:
    the draws (latents or task indices) and the scores."""
    scores = _scores(env, actor)
    return env.draws.copy(), scores


def _selection_env(job: dict[str, Any], config: DiAMetRConfig, sampler, model, train_tasks, seed: int):
    """``config.snapshot_tasks`` copies playing the member's own training distribution, for
    :func:`_keep_best_snapshot`: the real train split (epsilon = 0), train tasks drawn from the final ``q_phi``
    (in support), or the mix of imagined tasks ``z ~ q_phi`` (through Adapt-RS's sampler where it trains on
    one) and real train tasks that step 7 trains on (out of support)."""
    n = config.snapshot_tasks
    if sampler is None:
        return gym.make_vec(
            shiftbench.suite(job["suite"]).env_id, num_envs=n, vectorization_mode="vector_entry_point", split="train"
        )
    if job["in_support"]:
        return make_reweighted_envs(job["suite"], n, train_tasks, sampler, seed=seed)
    return make_imagined_envs(
        job["suite"],
        n,
        model,
        sampler,
        config.imagined_fraction,
        seed=seed,
        binary_reward=config.binary_imagined_reward,
    )


def _keep_best_snapshot(
    actor: RecurrentActor, snapshots: list[tuple[int, dict]], make_env, seed: int
) -> dict[str, Any]:
    """Load into ``actor`` the snapshot of largest mean score on one fixed set of meta-episodes.

    Every snapshot plays the same tasks (a fresh env from ``make_env()``, reset with ``seed``), so the scores are
    paired; ties go to the later iteration. With one snapshot nothing is played.

    Args:
        snapshots: ``(iteration, actor state_dict)`` of the last iterations, oldest first.

    Returns:
        ``{"iterations", "scores" (mean per snapshot; empty when nothing was played), "kept", "tasks"}``.
    """
    if len(snapshots) == 1:
        actor.load_state_dict(snapshots[0][1])
        return {"iterations": [snapshots[0][0]], "scores": [], "kept": snapshots[0][0], "tasks": 0}
    means, tasks = [], 0
    for _, state in snapshots:
        actor.load_state_dict(state)
        env = make_env()
        try:
            scores = _scores(env, actor, seed=seed)
        finally:
            env.close()
        means.append(float(scores.mean()))
        tasks = len(scores)
    best = len(means) - 1 - int(np.argmax(means[::-1]))  # the latest of the best
    actor.load_state_dict(snapshots[best][1])
    return {"iterations": [i for i, _ in snapshots], "scores": means, "kept": snapshots[best][0], "tasks": tasks}


def _load_task_model(family_dir: pathlib.Path) -> tuple[torch.nn.Module, dict[str, Any]]:
    saved = _load(family_dir / TASK_MODEL)
    config = DiAMetRConfig(**{**saved["config"], "adversary": AdversaryConfig(**saved["config"]["adversary"])})
    model = make_task_model(saved["kind"], saved["suite"], config)
    model.load_state_dict(saved["state"])
    return model.eval(), saved


def train_member(job: dict[str, Any]) -> dict[str, Any]:
    """Algorithm 3, steps 5-9, for one epsilon (runs in a worker process); returns the member's summary.

    epsilon = 0 has no adversary: it is RL2 (step 2) continued on the real train tasks for the members' budget.
    The member saved (``actor.pt``) is the best of the policies after its last ``config.snapshots`` iterations,
    each scored on the same ``config.snapshot_tasks`` fresh meta-episodes of the member's own training
    distribution (:func:`_selection_env`): recurrent SAC can end in a trough it would climb out of.
    """
    family_dir, epsilon = pathlib.Path(job["family_dir"]), job["epsilon"]
    config: DiAMetRConfig = job["config"]
    sac: SACConfig = job["sac"]
    torch.set_num_threads(sac.torch_threads)
    out = member_dir(family_dir, epsilon)
    out.mkdir(parents=True, exist_ok=True)
    checkpoint = out / MEMBER_CHECKPOINT
    seed = job["seed"] * 1000 + round(epsilon * 100)
    rejection = job["rejection_sampling"] and epsilon > 0  # appendix I's sampler and second multiplier

    rl2 = None if checkpoint.exists() else _rl2_learner(job["rl2_run"])  # loaded first: it sets torch's RNG
    learner = RecurrentSAC(job["suite"], sac, seed=seed)
    adversary = model = train_tasks = None
    if epsilon == 0:
        pass  # KL(p_train || q_phi) <= 0 leaves q_phi = p_train: the real train tasks, nothing to learn
    elif job["in_support"]:
        train_tasks = np.load(family_dir / TRAIN_TASKS)
        adversary = ReweightingAdversary(len(train_tasks), epsilon, config.adversary)
    else:
        model, saved = _load_task_model(family_dir)
        lower = job["previous_epsilon"] if rejection else 0.0  # appendix I: KL in (eps_{i-1}, eps_i)
        dims = saved["active_dims"] if config.adversary_dims == "active" else None
        adversary = GaussianAdversary(config.latent_dim, epsilon, config.adversary, lower_epsilon=lower, dims=dims)
    trace: dict[str, list[float]] = {"train_return": []}
    if adversary is not None:
        trace.update({"kl": [], "lambda": [], "imagined_return": []})
    if rejection:
        trace.update({"lambda_lower": [], "acceptance": []})
    iteration = 0
    snapshots: list[tuple[int, dict]] = []  # (iteration, actor state) of the last config.snapshots iterations
    if checkpoint.exists():
        state = _load(checkpoint)
        learner.load_state_dict(state["learner"])
        if adversary is not None:
            adversary.load_state_dict(state["adversary"])
        trace, iteration = state["trace"], int(state["iteration"])
        snapshots = [(int(i), actor) for i, actor in state["snapshots"]]
    else:  # step 5: warm start from the RL2 policy (networks, temperature, optimisers; a fresh buffer)
        learner.warm_start(rl2)
        rl2.envs.close()
    probe = sampler = None
    if adversary is None:
        imagined = np.zeros(sac.num_envs, dtype=bool)  # the learner's own envs: the real train split
    elif job["in_support"]:  # eq. 13: every copy plays train tasks drawn from q_phi
        learner.envs.close()
        sampler = adversary.sample
        learner.envs = make_reweighted_envs(job["suite"], sac.num_envs, train_tasks, sampler, seed=seed + iteration)
        probe = make_reweighted_envs(
            job["suite"], config.adversary.trajectories, train_tasks, adversary.sample, seed=seed + 7919 + iteration
        )
        imagined = np.ones(sac.num_envs, dtype=bool)
    else:
        learner.envs.close()
        sampler = (  # appendix I, step 7: only tasks the previous member's q^{i-1} gives log density <= beta
            RejectionSampler(adversary, job["previous_q"], config.rs_beta) if rejection else adversary.sample
        )
        binary = config.binary_imagined_reward
        learner.envs = make_imagined_envs(
            job["suite"],
            sac.num_envs,
            model,
            sampler,
            config.imagined_fraction,
            seed=seed + iteration,
            binary_reward=binary,
        )
        probe = make_imagined_envs(
            job["suite"],
            config.adversary.trajectories,
            model,
            adversary.sample,
            1.0,
            seed=seed + 7919 + iteration,
            binary_reward=binary,
        )
        imagined = learner.envs.imagined
    if probe is not None:
        probe.reset(seed=seed + iteration)
    started = time.perf_counter()
    logger = _member_logger(out, iteration)
    last_save = time.perf_counter()
    with StopRequest() as stop:
        while iteration < config.member_iterations:
            logs = learner.train_iteration()  # step 7 on the real/imagined mix
            if adversary is not None:
                for _ in range(config.adversary.iterations):  # step 8
                    z, returns = _imagined_returns(probe, learner.actor)
                    logs.update(adversary.update(z, returns))
                logs["adversary/lambda"] = adversary.update_lambda()  # step 9
                trace["kl"].append(adversary.kl())
                trace["lambda"].append(adversary.lam)
                trace["imagined_return"].append(float(returns.mean()))
            iteration += 1
            if iteration > config.member_iterations - config.snapshots:
                snapshots.append((iteration, {k: v.clone() for k, v in learner.actor.state_dict().items()}))
            trace["train_return"].append(logs["rollout/score"])
            if rejection:
                trace["lambda_lower"].append(adversary.lam_lower)
                trace["acceptance"].append(sampler.acceptance)
                logs.update(
                    {"adversary/lambda_lower": adversary.lam_lower, "adversary/rs_acceptance": sampler.acceptance}
                )
            logs.update({"member/iteration": iteration, "member/imagined_copies": int(imagined.sum())})
            for key, value in logs.items():
                logger.record(key, value)
            logger.dump(iteration)
            done = iteration == config.member_iterations
            if stop.requested or done or time.perf_counter() - last_save >= job["checkpoint_every_s"]:
                state = {
                    "learner": learner.state_dict(),
                    "adversary": None if adversary is None else adversary.state_dict(),
                    "trace": trace,
                    "iteration": iteration,
                    "snapshots": snapshots,
                }
                save_checkpoint(checkpoint, state, iteration=iteration, total=config.member_iterations)
                last_save = time.perf_counter()
            if stop.requested and not done:
                logger.close()
                raise Interrupted(f"member epsilon = {epsilon:g} stopped at iteration {iteration}, checkpoint saved")
    logger.close()
    learner.envs.close()
    if probe is not None:
        probe.close()

    def make_env():
        return _selection_env(job, config, sampler, model, train_tasks, seed + 104_729)

    kept = _keep_best_snapshot(learner.actor, snapshots, make_env, seed + 104_729)
    save_checkpoint(out / ACTOR, {"actor": learner.actor.state_dict(), "epsilon": epsilon}, epsilon=epsilon)
    summary = {
        "epsilon": epsilon,
        "iterations": iteration,
        "kl": 0.0 if adversary is None else adversary.kl(),
        "lambda": None if adversary is None else adversary.lam,
        "q_phi": None if adversary is None else adversary.summary(),  # None: p_train itself
        "trace": trace,
        "snapshots": kept,
        "wall_s": time.perf_counter() - started,  # of this session (a resumed member: since it resumed)
    }
    atomic_write(out / "member.json", lambda f: f.write(json.dumps(summary, indent=1).encode()))
    return summary


def _member_logger(out: pathlib.Path, iteration: int):
    from stable_baselines3.common.logger import configure

    logs = out / "logs"
    session = logs / str(len(list(logs.iterdir())) if logs.exists() else 0)
    return configure(str(session), ["csv", "tensorboard"])


# ------------------------------------------------------------------------------------------- 4. the family
#: Settings added to ``run.json`` after families had been made without them, each with the value that gives what the
#: code did before the setting existed: a family an earlier version started resumes (and is reused) as if it had it.
ADDED_SETTINGS: dict[tuple[str, ...], Any] = {("config", "adversary", "penalty"): 0.0}


def _settings(meta: dict[str, Any]) -> dict[str, Any]:
    """``meta`` (a ``run.json``) as plain JSON, with each of :data:`ADDED_SETTINGS` it lacks at its earlier value."""
    meta = json.loads(json.dumps(meta))
    for path, value in ADDED_SETTINGS.items():
        node = meta
        for key in path[:-1]:
            node = node.get(key) if isinstance(node, dict) else None
        if isinstance(node, dict):
            node.setdefault(path[-1], value)
    return meta


def _read(path: pathlib.Path) -> dict[str, Any]:
    """A JSON object of the family's, its problems as a :class:`FamilyError` naming the file."""
    try:
        return read_json(path)
    except FileFormatError as e:
        raise FamilyError(str(e)) from None


def _finished_member(family_dir: pathlib.Path, epsilon: float) -> dict[str, Any] | None:
    path = member_dir(family_dir, epsilon) / "member.json"
    return _read(path) if path.is_file() else None


def train_family(
    suite: str,
    rl2_run: str | os.PathLike,
    out: str | os.PathLike,
    budget: str = "default",
    seed: int | None = None,
    task_model: str | None = None,
    resume: bool = False,
    checkpoint_every_s: float = 120.0,
    progress: bool = True,
    rejection_sampling: bool = False,
    reuse_from: str | os.PathLike | None = None,
    **overrides,
) -> pathlib.Path:
    """Train the DiAMetR family of ``suite`` from a finished RL2 (recurrent-SAC) run into ``out``.

    Args:
        rl2_run: the epsilon = 0 run (``shiftbench train rl2 SUITE``).
        seed: the family's seed (default: the RL2 run's).
        task_model: out of support, ``"structured"`` (appendix A.1, the default) or ``"vanilla"`` (the Fig. 8
            ablation); in support none is learned (``None`` or ``"reweighting"``).
        resume: continue the family in ``out``, reusing every finished stage and member.
        rejection_sampling: the Adapt-RS variant (appendix I, out of support only): members of different
            support, trained one after another, each on latents its predecessor's ``q_phi`` gives log density
            ``<= rs_beta`` and with ``KL`` between the previous epsilon and its own.
        reuse_from: a family of the same RL2 run and settings but another task model (or Adapt-RS): its
            finished epsilon = 0 member is copied rather than trained again (:meth:`FamilyBuild.prepare`).
        **overrides: fields of :class:`DiAMetRConfig` (e.g. ``epsilons``).

    Returns:
        The path of ``family.json``.
    """
    build = FamilyBuild(
        suite,
        rl2_run,
        out,
        budget,
        seed,
        task_model,
        resume,
        checkpoint_every_s,
        rejection_sampling,
        reuse_from,
        **overrides,
    )
    jobs = build.prepare()
    start = time.perf_counter()
    try:
        with StopRequest():  # Ctrl-C: the members stop at their next checkpoint, this process waits for them
            while jobs:  # Adapt-RS hands out one member at a time: each needs its predecessor's q_phi
                _run_jobs(jobs, build.config.workers, progress)
                jobs = build.ready_jobs()
    except Interrupted as e:
        raise Interrupted(
            f"the DiAMetR family in {build.out}: {e}; resume with: shiftbench train diametr {build.suite} "
            f"--rl2 {build.rl2_run} --out {build.out} --resume"
        ) from None
    build.wall["members_s"] = time.perf_counter() - start
    return build.finish()


class FamilyBuild:
    """The stages of :func:`train_family` for a caller that runs the member jobs itself (``shiftbench reproduce``
    schedules every seed's members in one pool): :meth:`prepare` (checks, dataset, task model; returns the member
    jobs still to run, each for :func:`train_member`), then :meth:`finish`."""

    def __init__(
        self,
        suite: str,
        rl2_run: str | os.PathLike,
        out: str | os.PathLike,
        budget: str = "default",
        seed: int | None = None,
        task_model: str | None = None,
        resume: bool = False,
        checkpoint_every_s: float = 120.0,
        rejection_sampling: bool = False,
        reuse_from: str | os.PathLike | None = None,
        **overrides,
    ) -> None:
        from baselines.rl2.train import RunError, load_run, run_status

        name = shiftbench.suite(suite).name
        self.in_support = shiftbench.suite(name).support == "IS"
        task_model = resolve_variant(name, task_model, rejection_sampling)
        self.suite, self.rl2_run, self.out = name, pathlib.Path(rl2_run), pathlib.Path(out)
        self.rl2 = load_run(rl2_run, name)
        if self.rl2["backbone"] != "sac":
            raise FamilyError(f"{rl2_run} is an RL2 run with the {self.rl2['backbone']} backbone; DiAMetR needs sac")
        try:
            finished = (run_status(rl2_run) or {}).get("finished", False)
        except RunError as e:
            raise FamilyError(str(e)) from None
        if not finished:
            raise FamilyError(f"{rl2_run} is not finished: resume its training first")
        self.rejection_sampling = bool(rejection_sampling)
        self.config = diametr_config(name, budget, **overrides)
        self.task_model, self.resume, self.checkpoint_every_s = task_model, resume, checkpoint_every_s
        self._issued: set[float] = set()
        self.reuse_from = None if reuse_from is None else pathlib.Path(reuse_from)
        self.seed = self.rl2["seed"] if seed is None else seed
        self.meta = {
            "suite": name,
            "rl2_run": str(self.rl2_run.resolve()),
            "budget": budget,
            "seed": self.seed,
            "task_model": task_model,
            "rejection_sampling": self.rejection_sampling,
            "config": dataclasses.asdict(self.config),
        }
        self.wall: dict[str, float] = {}

    def prepare(self) -> list[dict[str, Any]]:
        out, config, name = self.out, self.config, self.suite
        meta_path = out / "run.json"
        if meta_path.exists():
            if not self.resume:
                raise FamilyError(
                    f"{out} already holds a family run; pass --resume to continue it or choose another --out"
                )
            saved = _read(meta_path)
            if saved.get("suite") != name:
                raise FamilyError(f"{out} holds a family of {saved.get('suite')!r}, not of {name}")
            if _settings(saved) != _settings(self.meta):
                raise FamilyError(f"{out} was started with other settings ({meta_path}); resume it with the same ones")
        elif self.resume:
            raise FamilyError(f"{out} holds no family run (no run.json) to resume; drop --resume to start one")
        else:
            writable_dir(out, "the family directory")
            atomic_write(meta_path, lambda f: f.write(json.dumps(self.meta, indent=1).encode()))

        if self.in_support:
            if not (out / TRAIN_TASKS).is_file():  # appendix B: the empirical train tasks q_phi reweights
                tasks = shiftbench.suite(name).empirical_train_tasks(config.n_train_tasks)
                atomic_write(out / TRAIN_TASKS, lambda f: np.save(f, np.asarray(tasks, dtype=np.float64)))
        else:
            self._task_model()
        if self.reuse_from is not None:
            self._reuse_zero_member(self.reuse_from)
        return self.ready_jobs()

    def _reuse_zero_member(self, source: pathlib.Path) -> None:
        """Copy ``source``'s finished epsilon = 0 member instead of training it again, where ``source`` is a family
        of the same RL2 run, seed, budget and config (another task model, or Adapt-RS): that member never sees a
        task model or an adversary, so its training is the same. Its ``member.json`` says where it came from."""
        import shutil

        if 0.0 not in self.config.epsilons or _finished_member(self.out, 0.0) is not None:
            return
        if _finished_member(source, 0.0) is None or not (source / "run.json").is_file():
            return

        def shared(meta: dict[str, Any]) -> dict[str, Any]:  # what the epsilon = 0 member's training depends on
            return {k: v for k, v in _settings(meta).items() if k not in ("task_model", "rejection_sampling")}

        if shared(_read(source / "run.json")) != shared(self.meta):
            return
        dest = member_dir(self.out, 0.0)
        copying = dest.with_name(dest.name + ".copying")
        shutil.rmtree(copying, ignore_errors=True)
        shutil.copytree(member_dir(source, 0.0), copying)
        summary = {**_read(copying / "member.json"), "copied_from": str(source.resolve())}
        atomic_write(copying / "member.json", lambda f: f.write(json.dumps(summary, indent=1).encode()))
        shutil.rmtree(dest, ignore_errors=True)  # a start of our own on the same training, if any
        copying.rename(dest)

    def ready_jobs(self) -> list[dict[str, Any]]:
        """The member jobs (for :func:`train_member`) not finished, not handed out before, and ready: every one
        at once, or under Adapt-RS each once its predecessor has finished (the first after epsilon = 0 needs
        only the prior, so it runs beside epsilon = 0)."""
        sac = SACConfig(**{**self.rl2["sac"], "layers": tuple(self.rl2["sac"]["layers"]), "eval_every": 0})
        jobs = []
        for i, e in enumerate(self.config.epsilons):
            previous = self.config.epsilons[i - 1] if i else None
            if e in self._issued or _finished_member(self.out, e) is not None:
                continue
            job = {
                "family_dir": str(self.out),
                "epsilon": e,
                "config": self.config,
                "sac": sac,
                "suite": self.suite,
                "seed": self.seed,
                "rl2_run": str(self.rl2_run),
                "checkpoint_every_s": self.checkpoint_every_s,
                "in_support": self.in_support,
                "rejection_sampling": self.rejection_sampling,
            }
            if self.rejection_sampling and previous is not None:
                if previous == 0:  # q^0 is the prior: nothing is needed from the epsilon = 0 member
                    previous_q = {"mu": [0.0] * self.config.latent_dim, "sigma": [1.0] * self.config.latent_dim}
                else:
                    before = _finished_member(self.out, previous)
                    if before is None:
                        break  # the predecessor is still training
                    previous_q = before["q_phi"]
                job.update({"previous_epsilon": previous, "previous_q": previous_q})
            jobs.append(job)
            self._issued.add(e)
        return jobs

    def _task_model(self) -> None:
        """Stages 1-2 out of support: the RL2 dataset and the task model fitted to it."""
        out, config = self.out, self.config
        if (out / TASK_MODEL).is_file():
            return
        start = time.perf_counter()
        if (out / DATASET).is_file():
            with np.load(out / DATASET) as f:
                data = {k: f[k] for k in f.files}
        else:
            data = extract_dataset(self.rl2_run, out / DATASET, config.dataset_episodes)
            self._stage_time("dataset_s", time.perf_counter() - start)
        start = time.perf_counter()
        model, losses, dims = train_task_model(data, self.suite, config, self.task_model, self.seed)
        saved = {
            "kind": self.task_model,
            "suite": self.suite,
            "config": dataclasses.asdict(config),
            "state": model.state_dict(),
            "losses": losses,
            "active_dims": dims,
        }
        save_checkpoint(out / TASK_MODEL, saved, kind=self.task_model)
        self._stage_time("task_model_s", time.perf_counter() - start)

    def _stage_time(self, name: str, seconds: float) -> None:
        """Keep a stage's wall time in ``stages.json`` (whichever process ran it), for ``family.json``."""
        path = self.out / STAGES
        times = _read(path) if path.is_file() else {}
        times[name] = round(seconds, 2)
        atomic_write(path, lambda f: f.write(json.dumps(times, indent=1).encode()))

    def finish(self) -> pathlib.Path:
        """Write ``family.json`` once every member has finished."""
        stages = _read(self.out / STAGES) if (self.out / STAGES).is_file() else {}
        members = [_finished_member(self.out, e) for e in self.config.epsilons]
        missing = [e for e, m in zip(self.config.epsilons, members, strict=True) if m is None]
        if missing:
            raise FamilyError(f"{self.out}: members {missing} have not finished")
        family = {
            **self.meta,
            "epsilons": list(self.config.epsilons),
            "members": [
                {
                    "epsilon": m["epsilon"],
                    "kl": m["kl"],
                    "lambda": m["lambda"],
                    "iterations": m["iterations"],
                    "q_phi": m["q_phi"],
                    "snapshots": m["snapshots"],
                    "path": str(member_dir(pathlib.Path("."), m["epsilon"]) / ACTOR),
                }
                for m in members
            ],
            "rl2_config": self.rl2["sac"],
            "warm_start": "every member starts from the RL2 policy's networks and trains member_iterations more",
            "code_version": shiftbench.__version__,
            "created": dt.datetime.now(dt.timezone.utc).isoformat(),
            "wall_s": {**stages, **self.wall},  # stages 1-2 (whichever process ran them) and the members
        }
        path = self.out / FAMILY
        atomic_write(path, lambda f: f.write(json.dumps(family, indent=1).encode()))
        return path


def _run_jobs(jobs: list[dict[str, Any]], workers: int, progress: bool) -> None:
    from tqdm.auto import tqdm

    bar = tqdm(total=len(jobs), desc="DiAMetR members", unit="member", disable=not progress or not jobs)
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            train_member(job)
            bar.update(1)
    else:
        with mp.get_context("spawn").Pool(min(workers, len(jobs)), initializer=ignore_sigint) as pool:
            for _ in pool.imap_unordered(train_member, jobs):
                bar.update(1)
    bar.close()


# ------------------------------------------------------------------------------------------------ loading
class Family:
    """A trained family: its metadata and one deterministic :class:`RL2Agent` per member, in epsilon order."""

    def __init__(self, directory: pathlib.Path, meta: dict[str, Any], agents: list[Agent]) -> None:
        self.directory, self.meta, self.agents = directory, meta, agents
        self.suite: str = meta["suite"]
        self.epsilons: list[float] = meta["epsilons"]

    def __len__(self) -> int:
        return len(self.agents)


def _check_family_meta(meta: dict[str, Any]) -> tuple[float, ...]:
    """The epsilons of a ``family.json``, after checking every field a loaded family reads."""
    from baselines.rl2.train import check_run_seed

    missing = [
        f for f in ("suite", "epsilons", "seed", "budget", "task_model", "rl2_run", "rl2_config") if f not in meta
    ]
    if missing:
        raise ValueError(f"field {missing[0]!r} is missing")
    if shiftbench.suite(meta["suite"]).name != meta["suite"]:
        raise ValueError(f"field 'suite' must be a suite's name, got {meta['suite']!r}")
    check_run_seed(meta["seed"], "field 'seed'")
    for field in ("budget", "task_model", "rl2_run"):
        if not isinstance(meta[field], str):
            raise ValueError(f"field {field!r} must be a string, got {meta[field]!r}")
    sac = meta["rl2_config"]
    if not isinstance(sac, dict) or not {"hidden", "layers", "cell"} <= set(sac):
        raise ValueError("field 'rl2_config' must hold the RL2 run's hidden, layers and cell")
    positive_int("rl2_config.hidden", sac["hidden"])
    if not isinstance(sac["layers"], list) or not sac["layers"]:
        raise ValueError(f"field 'rl2_config.layers' must be a list of layer widths, got {sac['layers']!r}")
    for width in sac["layers"]:
        positive_int("rl2_config.layers", width)
    if sac["cell"] not in ("lstm", "gru", None):
        raise ValueError(f"field 'rl2_config.cell' must be lstm, gru or null, got {sac['cell']!r}")
    if not isinstance(meta["epsilons"], list):
        raise ValueError(f"field 'epsilons' must be a list of numbers, got {meta['epsilons']!r}")
    return check_epsilons(meta["epsilons"])


def load_family(directory: str | os.PathLike, suite: str | None = None) -> Family:
    """Load a family directory; refuses one that is incomplete or belongs to another suite, naming what is wrong."""
    directory = pathlib.Path(directory)
    path = directory / FAMILY
    if not path.is_file():
        hint = " (its training did not finish: resume it)" if (directory / "run.json").is_file() else ""
        raise FamilyError(f"{directory} holds no family (no {FAMILY}){hint}")
    meta = _read(path)
    try:
        epsilons = _check_family_meta(meta)
    except (KeyError, TypeError, ValueError) as e:
        raise FamilyError(f"{path} is not a valid family file: {e}") from None
    if suite is not None and meta["suite"] != shiftbench.suite(suite).name:
        raise FamilyError(f"{directory} is a family of {meta['suite']}, not of {shiftbench.suite(suite).name}")
    sac = meta["rl2_config"]
    family = shiftbench.suite(meta["suite"]).family
    agents = []
    for epsilon in epsilons:
        actor_path = member_dir(directory, epsilon) / ACTOR
        if not actor_path.is_file():
            raise FamilyError(f"{directory} is incomplete: member epsilon = {epsilon:g} has no {actor_path.name}")
        actor = RecurrentActor(family.meta_obs_dim, family.action_dim, sac["hidden"], tuple(sac["layers"]), sac["cell"])
        try:
            actor.load_state_dict(_load(actor_path)["actor"])
        except (RuntimeError, KeyError) as e:
            raise FamilyError(f"{actor_path} is not a readable member ({e})") from None
        agents.append(RL2Agent(actor.eval(), deterministic=True))
    return Family(directory, meta, agents)


def epsilon_index(epsilons: Sequence[float], value: float) -> int:
    """The index of ``value`` in ``epsilons`` (a ValueError naming the allowed values otherwise)."""
    for i, e in enumerate(epsilons):
        if math.isclose(e, value):
            return i
    raise ValueError(f"epsilon {value!r} is not a member; the family has {list(epsilons)}")


#: The record's method name of each test-time rule (Fig. 9's DiAMetR (Adapt), (Mid), (Conservative)).
METHOD_OF_SELECTOR = {
    "thompson": "adapt",
    "cem": "cem",
    "uniform": "uniform",
    "mid": "mid",
    "conservative": "conservative",
}


class FamilyAgent(Agent):
    """A family as one agent of the scoring protocol.

    With an adaptive selector (``thompson``, ``cem``, ``uniform``), :meth:`adapt` runs the test-time selection
    (appendix C: 10 iterations x 25 meta-episodes on fresh tasks of the split) and returns the chosen member,
    the adaptation curve and what the selector did; it cannot act before it has adapted. With ``mid`` or
    ``conservative`` it is that fixed member and does not adapt.
    """

    def __init__(self, family: Family, selector: str = "thompson") -> None:
        from diametr.selection import SELECTORS

        if selector not in SELECTORS:
            raise FamilyError(f"selector must be one of {', '.join(SELECTORS)}, got {selector!r}")
        self.family, self.selector = family, selector
        n = len(family)
        self.fixed = {"mid": n // 2, "conservative": n - 1}.get(selector)

    @property
    def method(self) -> str:
        ablation = "-vanilla" if self.family.meta.get("task_model") == "vanilla" else ""
        rs = "-rs" if self.family.meta.get("rejection_sampling") else ""  # appendix I's DiAMetR (Adapt-RS)
        return f"diametr{ablation}-{METHOD_OF_SELECTOR[self.selector]}{rs}"

    def _member(self) -> Agent:
        if self.fixed is None:
            raise FamilyError(f"DiAMetR with the {self.selector} selector chooses its member at test time: adapt first")
        return self.family.agents[self.fixed]

    def reset(self, n: int) -> None:
        self._member().reset(n)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self._member().act(obs)

    def adapt(self, suite: str, split: str, iterations: int, meta_episodes: int, seed: int):
        if self.fixed is not None:
            return None
        from diametr.selection import select_member

        result = select_member(
            self.family.agents,
            suite,
            split,
            selector=self.selector,
            seed=seed,
            iterations=iterations,
            batch=meta_episodes,
            epsilons=self.family.epsilons,
        )
        selection = {
            "selector": self.selector,
            "epsilons": list(self.family.epsilons),
            "arms": [int(a) for a in result.arms],
            "scores": [float(s) for s in result.scores],
            "chosen": int(result.chosen),
        }
        return self.family.agents[result.chosen], [float(v) for v in result.iteration_means], selection
