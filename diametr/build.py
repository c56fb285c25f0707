"""Building a DiAMetR family (Algorithm 3) into one directory, stage by stage, resumable.

Out of support (PointNav-OOS, appendix A.1) the adversary is a Gaussian over a learned task model's latent; in
support (PointNav-IS, WindNav-IS; appendix B, eq. 13) it reweights a fixed set of empirical train tasks and no
task model is learned (stages 1-2 are then ``train_tasks.npy``). The stages, each reused when a run resumes
(``train_family(..., resume=True)``; the layout is :mod:`diametr.family`'s):

1. ``dataset.npz``: the meta-episodes of the epsilon = 0 (RL2) run's replay buffer (appendix L keeps 1e6 / H
   trajectories; we keep ``dataset_episodes``): observations, actions, rewards, mask (:mod:`diametr.task_fit`).
2. ``task_model.json``: the structured reward VAE of appendix A.1 (eq. 11; or the vanilla one of the Fig. 8
   ablation, or eq. 12's dynamics VAE) trained on the dataset, prior ``p_train(z) = N(0, I)``.
3. ``members/eps-<e>/``: one meta-policy per epsilon (:func:`diametr.member.train_member`), each warm-started
   from the RL2 policy and trained ``member_iterations`` more, so that every member has the same budget; members
   train as tasks of one :class:`~baselines.scheduler.Scheduler`, ``workers`` at a time (Ray), each under
   Adapt-RS after the member it samples against (:mod:`diametr.rejection`).
4. ``family.json``, written last: suite, epsilons, per member the KL reached, the lambda and KL traces,
   ``q_phi`` and the snapshot kept; the RL2 run it came from; the budget and the code version.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import os
import pathlib
import shutil
import time
from collections.abc import Callable
from typing import Any

import numpy as np

import shiftbench
from baselines.checkpoint import Interrupted, save_checkpoint
from baselines.rl2.ppo import PPOConfig
from baselines.rl2.recurrent_sac import SACConfig
from baselines.runs import hyperparameters
from baselines.scheduler import Scheduler
from diametr import rejection
from diametr.config import DiAMetRConfig, diametr_config
from diametr.family import (
    ACTOR,
    DATASET,
    FAMILY,
    MEMBER,
    RUN,
    STAGES,
    TASK_MODEL,
    TRAIN_TASKS,
    FamilyError,
    member_dir,
    read_family_file,
)
from diametr.member import MemberJob, train_member
from diametr.task_fit import extract_dataset, resolve_variant, task_model_state, train_task_model
from shiftbench.io import atomic_write, writable_dir
from shiftbench.suites import stored_suite

__all__ = ["FamilyBuild", "member_stage", "member_stages", "train_family"]


def _settings(meta: dict[str, Any]) -> dict[str, Any]:
    """``meta`` (a ``run.json``) as it reads back from JSON (tuples as lists), for comparing settings."""
    return json.loads(json.dumps(meta))


def _with_new_defaults(meta: dict[str, Any]) -> dict[str, Any]:
    """``meta`` (a ``run.json``) with the :class:`DiAMetRConfig` fields it was written without at their defaults:
    a field added since keeps, at its default, what the code before it did."""
    defaults = {f.name: f.default for f in dataclasses.fields(DiAMetRConfig) if f.default is not dataclasses.MISSING}
    config = meta.get("config")
    if not isinstance(config, dict):
        return meta
    return {**meta, "config": {**{k: v for k, v in defaults.items() if k not in config}, **config}}


def _finished_member(family_dir: pathlib.Path, epsilon: float) -> dict[str, Any] | None:
    """Member ``epsilon``'s ``member.json`` once it has finished, else ``None``."""
    path = member_dir(family_dir, epsilon) / MEMBER
    return read_family_file(path) if path.is_file() else None


def _write_json(path: pathlib.Path, value: dict[str, Any]) -> None:
    atomic_write(path, lambda f: f.write(json.dumps(value, indent=1).encode()))


def train_family(
    suite: str, rl2_run: str | os.PathLike, out: str | os.PathLike, progress: bool = True, **settings
) -> pathlib.Path:
    """Train the DiAMetR family of ``suite`` from a finished RL2 run (either backbone) into ``out``; the members
    train as tasks of one :class:`~baselines.scheduler.Scheduler` (``config.workers`` of them side by side).

    Args:
        rl2_run: the epsilon = 0 run (``shiftbench train rl2 SUITE``).
        progress: show the members as they finish.
        **settings: :class:`FamilyBuild`'s (``budget``, ``seed``, ``task_model``, ``resume``,
            ``checkpoint_every_s``, ``rejection_sampling``, ``reuse_from``), fields of :class:`DiAMetRConfig`
            (e.g. ``epsilons``) and ``address`` (a Ray cluster, :func:`baselines.scheduler.ray_address`).

    Returns:
        The path of ``family.json``.
    """
    address = settings.pop("address", None)
    build = FamilyBuild(suite, rl2_run, out, **settings)
    build.prepare()
    workers = build.config.workers
    scheduler = Scheduler("DiAMetR members", workers, address, progress, unit="member", shared=build.out)
    member_stages(scheduler, build.settings, after=None, label=lambda e: f"member_eps{e:g}")
    start = time.perf_counter()
    outcome = scheduler.run()
    if outcome.interrupted:
        raise Interrupted(
            f"the DiAMetR family in {build.out}: members stopped at their checkpoints; resume with: shiftbench "
            f"train diametr {build.suite} --rl2 {build.rl2_run} --out {build.out} --resume"
        )
    outcome.raise_failure()
    build.wall["members_s"] = time.perf_counter() - start
    return build.finish()


def member_stages(
    scheduler: Scheduler, family: dict[str, Any], after: str | None, label: Callable[[float], str]
) -> list[str]:
    """Add to ``scheduler`` a stage per member of ``family`` (:attr:`FamilyBuild.settings`) that has not
    finished, each after stage ``after`` (the family's first stages; ``None``: done); under Adapt-RS each member
    also after its predecessor, whose final ``q_phi`` it samples against. Returns their labels."""
    config = diametr_config(family["suite"], family.get("budget", "default"), **family.get("overrides", {}))
    previous, labels = after, []
    for epsilon in config.epsilons:
        if _finished_member(pathlib.Path(family["out"]), epsilon) is not None:
            previous = after  # its q_phi is on disk
            continue
        stage = scheduler.add(label(epsilon), member_stage, (family, epsilon), after=[previous], long=True)
        # Adapt-RS: the next member samples against this one's final q_phi; after epsilon = 0 against the prior,
        # so that one trains beside it (rejection.previous_q_phi)
        previous = stage if family.get("rejection_sampling") and epsilon != 0 else after
        labels.append(stage)
    return labels


def member_stage(job: tuple[dict[str, Any], float]) -> bool:
    """Train (or resume) one member of a family, in whichever process the scheduler gives it; whether it
    trained (``False``: it had finished, or its first stages copied it from ``reuse_from``)."""
    family, epsilon = job
    if _finished_member(pathlib.Path(family["out"]), epsilon) is not None:
        return False
    member = FamilyBuild.from_settings(family, resume=True).member_job(epsilon)
    if member is None:
        raise FamilyError(f"{family['out']}: member {epsilon:g}'s predecessor has not finished")
    train_member(member)
    return True


class FamilyBuild:
    """The stages of :func:`train_family`, each callable in its own process (``shiftbench reproduce`` schedules
    every seed's as tasks of one scheduler): :meth:`prepare` (checks, dataset, task model), each member's
    :meth:`member_job` for :func:`diametr.member.train_member` (:func:`member_stages` orders them), then
    :meth:`finish`.

    Args:
        rl2_run: the epsilon = 0 run (``shiftbench train rl2 SUITE``).
        budget: the row of :mod:`diametr.config`'s table.
        seed: the family's seed (default: the RL2 run's).
        task_model: out of support, ``"structured"`` (appendix A.1, the default) or ``"vanilla"`` (the Fig. 8
            ablation); in support none is learned (``None`` or ``"reweighting"``).
        resume: continue the family in ``out``, reusing every finished stage and member.
        checkpoint_every_s: seconds of a member's work between two of its checkpoints.
        rejection_sampling: the Adapt-RS variant (appendix I, out of support only): members of different
            support, trained one after another, each on latents its predecessor's ``q_phi`` gives log density
            ``<= rs_beta`` and with ``KL`` between the previous epsilon and its own.
        reuse_from: a family of the same RL2 run and settings but another task model (or Adapt-RS): its
            finished epsilon = 0 member is copied rather than trained again (:meth:`prepare`).
        **overrides: fields of :class:`DiAMetRConfig` (e.g. ``epsilons``).
    """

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
        name = shiftbench.suite(suite).versioned_name
        #: the keywords that make this build again (a member's stage does, in its own process: the paths are
        #: absolute, as that process may run in another directory, on another node)
        self.settings = {
            "suite": name,
            "rl2_run": os.path.abspath(rl2_run),
            "out": os.path.abspath(out),
            "budget": budget,
            "seed": seed,
            "task_model": task_model,
            "checkpoint_every_s": checkpoint_every_s,
            "rejection_sampling": bool(rejection_sampling),
            "reuse_from": None if reuse_from is None else os.path.abspath(reuse_from),
            "overrides": dict(overrides),
        }
        self.in_support = shiftbench.suite(name).support == "IS"
        task_model = resolve_variant(name, task_model, rejection_sampling)
        self.suite, self.rl2_run, self.out = name, pathlib.Path(rl2_run), pathlib.Path(out)
        self.rl2 = _finished_rl2_run(rl2_run, name)
        self.rejection_sampling = bool(rejection_sampling)
        self.config = diametr_config(name, budget, **overrides)
        self.task_model, self.resume, self.checkpoint_every_s = task_model, resume, checkpoint_every_s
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

    @classmethod
    def from_settings(cls, settings: dict[str, Any], resume: bool) -> FamilyBuild:
        """The build of :attr:`settings` (``overrides`` holds the :class:`DiAMetRConfig` fields)."""
        keywords = {k: v for k, v in settings.items() if k != "overrides"}
        return cls(**keywords, **settings.get("overrides", {}), resume=resume)

    def prepare(self) -> None:
        """Check or write ``run.json``, run stages 1-2 where missing, copy a reusable epsilon = 0 member; then
        each member's job is :meth:`member_job`'s."""
        self._check_run_json()
        if self.in_support:
            if not (self.out / TRAIN_TASKS).is_file():  # appendix B: the empirical train tasks q_phi reweights
                tasks = shiftbench.suite(self.suite).empirical_train_tasks(self.config.n_train_tasks)
                atomic_write(self.out / TRAIN_TASKS, lambda f: np.save(f, np.asarray(tasks, dtype=np.float64)))
        else:
            self._task_model()
        if self.reuse_from is not None:
            self._reuse_zero_member(self.reuse_from)

    def _check_run_json(self) -> None:
        """A new family writes its settings to ``run.json``; a resumed one must have been started with the same."""
        out, meta_path = self.out, self.out / RUN
        if meta_path.exists():
            if not self.resume:
                raise FamilyError(
                    f"{out} already holds a family run; pass --resume to continue it or choose another --out"
                )
            saved = read_family_file(meta_path)
            if isinstance(saved.get("suite"), str):  # families started before versions: version 0
                saved["suite"] = stored_suite(saved["suite"]).versioned_name
            if saved.get("suite") != self.suite:
                raise FamilyError(f"{out} holds a family of {saved.get('suite')!r}, not of {self.suite}")
            if _settings(_with_new_defaults(saved)) != _settings(self.meta):
                raise FamilyError(f"{out} was started with other settings ({meta_path}); resume it with the same ones")
        elif self.resume:
            raise FamilyError(f"{out} holds no family run (no run.json) to resume; drop --resume to start one")
        else:
            writable_dir(out, "the family directory")
            _write_json(meta_path, self.meta)

    def _reuse_zero_member(self, source: pathlib.Path) -> None:
        """Copy ``source``'s finished epsilon = 0 member instead of training it again, where ``source`` is a family
        of the same RL2 run, seed, budget and config (another task model, or Adapt-RS): that member never sees a
        task model or an adversary, so its training is the same. Its ``member.json`` says where it came from."""
        if 0.0 not in self.config.epsilons or _finished_member(self.out, 0.0) is not None:
            return
        if _finished_member(source, 0.0) is None or not (source / RUN).is_file():
            return

        def shared(meta: dict[str, Any]) -> dict[str, Any]:  # what the epsilon = 0 member's training depends on
            settings = _settings(_with_new_defaults(meta))
            settings["suite"] = stored_suite(settings["suite"]).versioned_name  # started before versions: v0
            return {k: v for k, v in settings.items() if k not in ("task_model", "rejection_sampling")}

        if shared(read_family_file(source / RUN)) != shared(self.meta):
            return
        dest = member_dir(self.out, 0.0)
        copying = dest.with_name(dest.name + ".copying")
        shutil.rmtree(copying, ignore_errors=True)
        shutil.copytree(member_dir(source, 0.0), copying)
        _write_json(copying / MEMBER, {**read_family_file(copying / MEMBER), "copied_from": str(source.resolve())})
        shutil.rmtree(dest, ignore_errors=True)  # a start of our own on the same training, if any
        copying.rename(dest)

    def member_job(self, epsilon: float) -> MemberJob | None:
        """The job of member ``epsilon`` (which may have started: it resumes from its checkpoint); ``None`` under
        Adapt-RS while its predecessor has not finished."""
        epsilons = self.config.epsilons
        if epsilon not in epsilons:
            raise ValueError(f"epsilon must be one of the family's {list(epsilons)}, got {epsilon!r}")
        i, previous = epsilons.index(epsilon), {}
        if self.rejection_sampling and i:
            previous_q = rejection.previous_q_phi(epsilons[i - 1], self.config.latent_dim, self._finished_q_phi)
            if previous_q is None:
                return None
            previous = {"previous_epsilon": epsilons[i - 1], "previous_q": previous_q}
        return self._job(epsilon, hyperparameters(self.rl2), **previous)

    def _finished_q_phi(self, epsilon: float) -> dict[str, Any] | None:
        """The final ``q_phi`` of member ``epsilon``, or ``None`` while it has not finished."""
        member = _finished_member(self.out, epsilon)
        return None if member is None else member["q_phi"]

    def _job(self, epsilon: float, rl2: SACConfig | PPOConfig, **previous) -> MemberJob:
        return MemberJob(
            family_dir=str(self.out),
            epsilon=epsilon,
            suite=self.suite,
            seed=self.seed,
            rl2_run=str(self.rl2_run),
            config=self.config,
            backbone=self.rl2["backbone"],
            rl2=rl2,
            in_support=self.in_support,
            checkpoint_every_s=self.checkpoint_every_s,
            rejection_sampling=self.rejection_sampling,
            **previous,
        )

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
        model, losses, dims, aggregate = train_task_model(data, self.suite, config, self.task_model, self.seed)
        saved = task_model_state(model, self.task_model, self.suite, config, losses, dims, aggregate)
        save_checkpoint(out / TASK_MODEL, saved, kind=self.task_model)
        self._stage_time("task_model_s", time.perf_counter() - start)

    def _stage_time(self, name: str, seconds: float) -> None:
        """Keep a stage's wall time in ``stages.json`` (whichever process ran it), for ``family.json``."""
        path = self.out / STAGES
        times = read_family_file(path) if path.is_file() else {}
        times[name] = round(seconds, 2)
        _write_json(path, times)

    def finish(self) -> pathlib.Path:
        """Write ``family.json`` once every member has finished."""
        stages = read_family_file(self.out / STAGES) if (self.out / STAGES).is_file() else {}
        members = [_finished_member(self.out, e) for e in self.config.epsilons]
        missing = [e for e, m in zip(self.config.epsilons, members, strict=True) if m is None]
        if missing:
            raise FamilyError(f"{self.out}: members {missing} have not finished")
        family = {
            **self.meta,
            "epsilons": list(self.config.epsilons),
            "members": [_member_entry(m) for m in members],
            "backbone": self.rl2["backbone"],
            "rl2_config": self.rl2[self.rl2["backbone"]],
            "warm_start": "every member starts from the RL2 policy's networks and trains member_iterations more",
            "code_version": shiftbench.__version__,
            "created": dt.datetime.now(dt.timezone.utc).isoformat(),
            "wall_s": {**stages, **self.wall},  # stages 1-2 (whichever process ran them) and the members
        }
        path = self.out / FAMILY
        _write_json(path, family)
        return path


def _member_entry(member: dict[str, Any]) -> dict[str, Any]:
    """A member's entry in ``family.json``, from its ``member.json``."""
    keys = ("epsilon", "kl", "lambda", "iterations", "q_phi", "snapshots")
    return {**{k: member[k] for k in keys}, "path": str(member_dir(pathlib.Path("."), member["epsilon"]) / ACTOR)}


def _finished_rl2_run(rl2_run: str | os.PathLike, suite: str) -> dict[str, Any]:
    """The ``config.json`` of the RL2 run a family of ``suite`` starts from (either backbone), checked finished."""
    from baselines.runs import RunError, load_run, run_status

    run = load_run(rl2_run, suite)
    if run["method"] != "rl2":
        raise FamilyError(f"{rl2_run} is a {run['method']} run: a family starts from an RL2 run")
    try:
        finished = (run_status(rl2_run) or {}).get("finished", False)
    except RunError as e:
        raise FamilyError(str(e)) from None
    if not finished:
        raise FamilyError(f"{rl2_run} is not finished: resume its training first")
    return run
