"""A trained DiAMetR family on disk: its directory layout, loading it, and the family as one scoring agent.

Layout of a family directory (:mod:`diametr.build` writes it, stage by stage)::

    run.json                  the settings it was started with (a resume must match them)
    dataset.npz               stage 1, out of support: the RL2 run's meta-episodes
    task_model.json           stage 2, out of support: the task model (or train_tasks.npy in support)
    members/eps-<e>/          stage 3: checkpoint.json, actor.json (the member kept), member.json, logs/
    family.json               stage 4, written last: suite, epsilons, per member its KL, lambda, q_phi, snapshot

Every ``.json`` above that holds tensors is a :mod:`baselines.checkpoint` manifest: the tensors are in a file
beside it named by its SHA-256, checked on load and read without unpickling code.
"""

from __future__ import annotations

import math
import os
import pathlib
from collections.abc import Sequence
from typing import Any

import numpy as np

import shiftbench
from baselines.agent import Agent
from baselines.checkpoint import CheckpointError, load_checkpoint
from baselines.learner import Learner
from baselines.registry import policy_agent
from baselines.rl2 import BACKBONES
from diametr import SELECTORS, rejection
from diametr.config import check_epsilons
from diametr.selection import fixed_arm, select_member
from shiftbench.io import FileFormatError, read_json
from shiftbench.suites import stored_suite

__all__ = [
    "FAMILY",
    "FamilyAgent",
    "FamilyError",
    "PolicyFamily",
    "epsilon_index",
    "family_method",
    "load_family",
    "member_dir",
    "variant_tag",
]

FAMILY = "family.json"
RUN = "run.json"
DATASET = "dataset.npz"
TASK_MODEL = "task_model.json"
TRAIN_TASKS = "train_tasks.npy"
STAGES = "stages.json"
MEMBER = "member.json"
MEMBER_CHECKPOINT = "checkpoint.json"
ACTOR = "actor.json"
#: The task model of the Fig. 8 ablation, whose families and records carry :data:`VANILLA_TAG`.
VANILLA = "vanilla"
VANILLA_TAG = "-vanilla"


class FamilyError(ValueError):
    """A family directory that cannot be trained into or loaded as asked; the message says which and why."""


def member_dir(family_dir: str | os.PathLike, epsilon: float) -> pathlib.Path:
    """The directory of member ``epsilon`` in ``family_dir``: ``members/eps-<epsilon:g>``."""
    return pathlib.Path(family_dir) / "members" / f"eps-{epsilon:g}"


#: What a family's names add for the backbone of its RL2 run: nothing for the paper's recurrent SAC.
BACKBONE_TAGS = {"sac": "", "ppo": "-ppo"}


def variant_tag(task_model: str | None, rejection_sampling: bool, backbone: str = "sac") -> str:
    """What a family's directory and method names add for its variant: ``-ppo`` (members on RecurrentPPO),
    ``-vanilla`` (Fig. 8), ``-rs`` (Adapt-RS), in that order, or nothing (``diametr{tag}-SUITE-seedN``)."""
    vanilla = VANILLA_TAG if task_model == VANILLA else ""
    return BACKBONE_TAGS[backbone] + vanilla + rejection.suffix(rejection_sampling)


def family_method(selector: str, task_model: str | None, rejection_sampling: bool, backbone: str = "sac") -> str:
    """The records' method name of a family scored with ``selector``: ``diametr[-ppo][-vanilla]-<rule>[-rs]``
    (e.g. appendix I's ``diametr-adapt-rs``)."""
    prefix = BACKBONE_TAGS[backbone] + (VANILLA_TAG if task_model == VANILLA else "")
    return f"diametr{prefix}-{selector}{rejection.suffix(rejection_sampling)}"


def read_family_file(path: pathlib.Path) -> dict[str, Any]:
    """A JSON object of the family's, its problems as a :class:`FamilyError` naming the file."""
    try:
        return read_json(path)
    except FileFormatError as e:
        raise FamilyError(str(e)) from None


def load_family_checkpoint(path: pathlib.Path) -> dict[str, Any]:
    """A checkpoint of the family's (tensors included), its problems as a :class:`FamilyError` naming the file."""
    try:
        return load_checkpoint(path)
    except CheckpointError as e:
        raise FamilyError(str(e)) from None


def load_rl2_learner(rl2_run: str | os.PathLike) -> Learner:
    """The learner of the RL2 run a family starts from (checked finished by :class:`diametr.build.FamilyBuild`)."""
    from baselines.runs import RunError, load_learner, load_run

    try:
        return load_learner(rl2_run, load_run(rl2_run))[0]
    except RunError as e:
        raise FamilyError(str(e)) from None


# ------------------------------------------------------------------------------------------------ loading
class PolicyFamily:
    """A trained DiAMetR family of meta-policies: its metadata and one deterministic scoring agent per member, in
    epsilon order (not :class:`shiftbench.suites.Family`, a family of environments)."""

    def __init__(self, directory: pathlib.Path, meta: dict[str, Any], agents: list[Agent]) -> None:
        self.directory, self.meta, self.agents = directory, meta, agents
        self.suite: str = meta["suite"]
        self.epsilons: list[float] = meta["epsilons"]

    def __len__(self) -> int:
        return len(self.agents)


def _check_family_meta(meta: dict[str, Any]) -> tuple[float, ...]:
    """The epsilons of a ``family.json``, after checking every field a loaded family reads."""
    from baselines.runs import check_run_seed

    missing = [
        f for f in ("suite", "epsilons", "seed", "budget", "task_model", "rl2_run", "rl2_config") if f not in meta
    ]
    if missing:
        raise ValueError(f"field {missing[0]!r} is missing")
    meta["suite"] = stored_suite(meta["suite"]).versioned_name  # families made before versions: version 0
    check_run_seed(meta["seed"], "field 'seed'")
    for field in ("budget", "task_model", "rl2_run"):
        if not isinstance(meta[field], str):
            raise ValueError(f"field {field!r} must be a string, got {meta[field]!r}")
    _member_config(meta)
    if not isinstance(meta["epsilons"], list):
        raise ValueError(f"field 'epsilons' must be a list of numbers, got {meta['epsilons']!r}")
    return check_epsilons(meta["epsilons"])


def _member_config(meta: dict[str, Any]):
    """``(backbone, hyperparameters)`` of a family's members: its RL2 run's (``backbone`` absent: recurrent SAC,
    the only one before families trained on RecurrentPPO), checked field by field."""
    from baselines.runs import hyperparameters

    backbone = meta.get("backbone", "sac")
    if backbone not in BACKBONES:
        raise ValueError(f"field 'backbone' must be one of {', '.join(BACKBONES)}, got {backbone!r}")
    if not isinstance(meta["rl2_config"], dict):
        raise ValueError(f"field 'rl2_config' must hold the RL2 run's {backbone} hyperparameters")
    try:
        return backbone, hyperparameters({"backbone": backbone, backbone: meta["rl2_config"]})
    except (TypeError, ValueError) as e:
        raise ValueError(f"field 'rl2_config': {e}") from None


def load_family(directory: str | os.PathLike, suite: str | None = None) -> PolicyFamily:
    """Load a family directory; refuses one that is incomplete or belongs to another suite, naming what is wrong."""
    directory = pathlib.Path(directory)
    path = directory / FAMILY
    if not path.is_file():
        hint = " (its training did not finish: resume it)" if (directory / RUN).is_file() else ""
        raise FamilyError(f"{directory} holds no family (no {FAMILY}){hint}")
    meta = read_family_file(path)
    try:
        epsilons = _check_family_meta(meta)
    except (KeyError, TypeError, ValueError) as e:
        raise FamilyError(f"{path} is not a valid family file: {e}") from None
    if suite is not None and meta["suite"] != shiftbench.suite(suite).versioned_name:
        raise FamilyError(
            f"{directory} is a family of {meta['suite']}, not of {shiftbench.suite(suite).versioned_name}"
        )
    backbone, config = _member_config(meta)
    agents = []
    for epsilon in epsilons:
        actor_path = member_dir(directory, epsilon) / ACTOR
        if not actor_path.is_file():
            raise FamilyError(f"{directory} is incomplete: member epsilon = {epsilon:g} has no {actor_path.name}")
        try:
            agents.append(policy_agent(backbone, meta["suite"], config, load_family_checkpoint(actor_path)["actor"]))
        except (RuntimeError, KeyError) as e:
            raise FamilyError(f"{actor_path} is not a readable member ({e})") from None
    return PolicyFamily(directory, meta, agents)


def epsilon_index(epsilons: Sequence[float], value: float) -> int:
    """The index of ``value`` in ``epsilons`` (a ValueError naming the allowed values otherwise)."""
    for i, e in enumerate(epsilons):
        if math.isclose(e, value):
            return i
    raise ValueError(f"epsilon {value!r} is not a member; the family has {list(epsilons)}")


# ------------------------------------------------------------------------------------ the family as an agent


class FamilyAgent(Agent):
    """A family as one agent of the scoring protocol.

    With an adaptive selector (``adapt``: Thompson sampling, ``cem``, ``uniform``), :meth:`adapt` runs the test-time
    selection (appendix C: 10 iterations x 25 meta-episodes on fresh tasks of the split) and returns the chosen member,
    the adaptation curve and what the selector did; it cannot act before it has adapted. With ``mid`` or
    ``conservative`` it is that fixed member (:func:`diametr.selection.fixed_arm`) and does not adapt.
    """

    def __init__(self, family: PolicyFamily, selector: str = "adapt") -> None:
        if selector not in SELECTORS:
            raise FamilyError(f"selector must be one of {', '.join(SELECTORS)}, got {selector!r}")
        self.family, self.selector = family, selector
        self.fixed = fixed_arm(selector, len(family))

    @property
    def method(self) -> str:
        """The records' method name: ``diametr[-ppo][-vanilla]-<rule>[-rs]`` (e.g. appendix I's
        ``diametr-adapt-rs``)."""
        meta = self.family.meta
        rs = bool(meta.get("rejection_sampling"))
        return family_method(self.selector, meta.get("task_model"), rs, meta.get("backbone", "sac"))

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
