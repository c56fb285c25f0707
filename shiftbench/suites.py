"""The registry of env families (Table 1) and suites with their splits (Table 2): the single source of truth.

Tests, benchmarks, the leaderboard and ``shiftbench list`` loop over :func:`suites`, never over a hand-written list.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import inspect
import json
import math
import numbers
import os
import pathlib
import zlib
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from gymnasium.envs.registration import load_env_creator

from shiftbench.distributions import Exponential, MagnitudeLaw, TaskDistribution, Uniform, describe

__all__ = ["FAMILIES", "PINNED_FINGERPRINTS", "Family", "Suite", "stored_path", "stored_suite", "suite", "suites"]

#: Number of held-out tasks per split used for scoring, and of empirical train tasks ``n_tr`` (appendix B).
N_HELDOUT = 100
N_EMPIRICAL_TRAIN = 200


@dataclass(frozen=True)
class Family:
    """One env family of Table 1.

    Attributes:
        name: family name used in IDs (``PointNav``).
        obs_dim: dimension of the plain env's observation (before the meta-episode's additions).
        action_dim: dimension of the action.
        horizon: ``H``, steps of one inner episode.
        frame_skip: simulator steps per env step.
        k: inner episodes per meta-episode.
        shifts: ``"reward"`` (the task is a target ``s_T``) or ``"dynamics"`` (the task is a wind ``w_T``).
        entry_point: ``"module:Class"`` of the plain env, ``None`` while the family has no env yet.
        physics_entry_point: ``"module:Class"`` of the batched physics its native vector env steps, if any (a
            :class:`shiftbench.envs.base.BatchedPhysics`: numpy for PointNav and WindNav, ``mujoco.rollout`` for
            WheeledNav and the Ant families).
    """

    name: str
    obs_dim: int
    action_dim: int
    horizon: int
    frame_skip: int
    k: int
    shifts: str
    entry_point: str | None = None
    physics_entry_point: str | None = None

    @property
    def meta_obs_dim(self) -> int:
        """Dimension of the meta-episode observation ``[obs, prev_action, prev_reward, flag]``."""
        return self.obs_dim + self.action_dim + 2

    @property
    def reward_dims(self) -> tuple[int, ...] | None:
        """The observation entries the reward depends on, as the plain env declares them
        (:attr:`shiftbench.envs.base.TaskEnv.reward_dims`; ``None`` without an env or a declaration)."""
        if self.entry_point is None:
            return None
        return getattr(load_env_creator(self.entry_point), "reward_dims", None)


@dataclass(frozen=True)
class Suite:
    """A family with a train split and its shifted test splits ``test-0 ... test-(K-1)`` (Table 2).

    Example:
        >>> import shiftbench
        >>> s = shiftbench.suite("PointNav-OOS")
        >>> s.split_names[:2], str(s.split("test-1").magnitude)
        (('train', 'test-0'), 'U(0.5, 0.55)')
        >>> s.heldout_tasks("test-1").shape
        (100, 2)
    """

    family: Family
    support: str  # "OOS" (out-of-support shifts) or "IS" (in-support shifts)
    train: TaskDistribution
    tests: tuple[TaskDistribution, ...]
    version: int = 0
    #: What changed from the previous version and why (empty for version 0).
    changes: str = ""

    @property
    def name(self) -> str:
        """The suite's name without its version, as Table 2 calls it (``"WindNav-OOS"``)."""
        return f"{self.family.name}-{self.support}"

    @property
    def versioned_name(self) -> str:
        """The name of this version (``"WindNav-OOS-v1"``): what run directories, configs and records store."""
        return f"{self.name}-v{self.version}"

    @property
    def env_id(self) -> str:
        return f"ShiftBench/{self.versioned_name}"

    @property
    def superseded(self) -> bool:
        """Whether a later version of this suite exists (it stays registered and scoreable)."""
        return self.version < suite(self.name).version

    @functools.cached_property
    def fingerprint(self) -> str:
        """16 hex digits of a SHA-256 of what a score on this suite depends on: its ID and version, the family
        (Table 1's dimensions, H, k, entry points), every split's task law, the physics defaults (the keyword
        defaults of the env and of its batched physics) and the held-out and empirical train task arrays.

        A record carries the fingerprint of the suite it was measured on: two records of one suite with
        different fingerprints were measured on different definitions of it and do not aggregate.
        """
        spec = {
            "id": self.env_id,
            "version": self.version,
            "family": dataclasses.asdict(self.family),
            "support": self.support,
            "splits": {name: repr(self.split(name)) for name in self.split_names},
            "physics": {
                entry: _keyword_defaults(entry)
                for entry in (self.family.entry_point, self.family.physics_entry_point)
                if entry is not None
            },
        }
        digest = hashlib.sha256(json.dumps(spec, sort_keys=True).encode())
        for name in self.split_names:
            digest.update(np.ascontiguousarray(self.heldout_tasks(name), dtype="<f8").tobytes())
        digest.update(np.ascontiguousarray(self.empirical_train_tasks(), dtype="<f8").tobytes())
        return digest.hexdigest()[:16]

    @property
    def has_env(self) -> bool:
        return self.family.entry_point is not None

    @property
    def split_names(self) -> tuple[str, ...]:
        return ("train", *tuple(f"test-{i}" for i in range(len(self.tests))))

    def split(self, name: str) -> TaskDistribution:
        """The task distribution of split ``name`` (``"train"``, ``"test-0"``, ...)."""
        names = self.split_names
        if not (isinstance(name, str) and name in names):
            raise ValueError(f"split must be one of {', '.join(names)} for {self.name}, got {describe(name)}")
        return self.train if name == "train" else self.tests[names.index(name) - 1]

    def _rng(self, purpose: str) -> np.random.Generator:
        # A stable seed per (suite, purpose): two people scoring the same agent see the same tasks.
        return np.random.default_rng(zlib.crc32(f"shiftbench/{self.name}/{purpose}".encode()))

    def heldout_tasks(self, split: str, n: int = N_HELDOUT) -> np.ndarray:
        """The fixed, seeded held-out tasks of ``split`` used for scoring, shape ``(n, 2)``."""
        return self.split(split).sample(self._rng(f"heldout/{split}"), n)

    def empirical_train_tasks(self, n: int = N_EMPIRICAL_TRAIN) -> np.ndarray:
        """The ``n_tr`` empirical train tasks that in-support reweighting works on (appendix B), ``(n, 2)``."""
        return self.train.sample(self._rng("empirical-train"), n)


#: Keywords that change how an env is drawn or computed (frames, threads), not what it does: left out of the
#: fingerprint.
_NOT_PHYSICS = ("render_mode", "width", "height", "num_threads")


def _keyword_defaults(entry_point: str) -> dict[str, float | int | str | bool | None]:
    """The keyword defaults of ``module:Class``'s constructor that are plain values (the physics' settings)."""
    parameters = inspect.signature(load_env_creator(entry_point)).parameters
    plain = (numbers.Number, str, bool, type(None))
    return {
        k: p.default
        for k, p in parameters.items()
        if p.default is not inspect.Parameter.empty and isinstance(p.default, plain) and k not in _NOT_PHYSICS
    }


def _families() -> dict[str, Family]:
    point = "shiftbench.envs.point_nav"
    wind = "shiftbench.envs.wind_nav"
    ant = "shiftbench.envs.ant_nav"
    wheeled = "shiftbench.envs.wheeled_nav"
    push = "shiftbench.envs.block_push"
    loc = "shiftbench.envs.object_loc"
    rows = [
        Family("PointNav", 2, 2, 60, 1, 2, "reward", f"{point}:PointNavEnv", f"{point}:PointNavPhysics"),
        Family("WindNav", 2, 2, 25, 1, 1, "dynamics", f"{wind}:WindNavEnv", f"{wind}:WindNavPhysics"),
        Family("WheeledNav", 12, 2, 60, 10, 2, "reward", f"{wheeled}:WheeledNavEnv", f"{wheeled}:WheeledNavPhysics"),
        Family("AntNav", 29, 8, 200, 5, 2, "reward", f"{ant}:AntNavEnv", f"{ant}:AntNavPhysics"),
        Family("DenseAntNav", 29, 8, 200, 5, 2, "reward", f"{ant}:DenseAntNavEnv", f"{ant}:DenseAntNavPhysics"),
        Family("ObjectLoc", 17, 6, 50, 10, 2, "reward", f"{loc}:ObjectLocEnv"),
        Family("BlockPush", 10, 4, 60, 10, 2, "reward", f"{push}:BlockPushEnv"),
    ]
    return {f.name: f for f in rows}


#: Table 1 as the families' first versions were built, by family name.
_FIRST_FAMILIES: dict[str, Family] = _families()

#: WindNav v1: the same Table 1 row on the inertial physics.
_WINDNAV_V1 = dataclasses.replace(
    _FIRST_FAMILIES["WindNav"],
    entry_point="shiftbench.envs.wind_nav:WindNavV1Env",
    physics_entry_point="shiftbench.envs.wind_nav:WindNavV1Physics",
)
_WINDNAV_V1_CHANGES = (
    "the wind is a force on a point mass whose velocity is not observed, with less thrust and a smaller success "
    "radius: in v0 the action overcame the strongest test wind from any direction, so plain position feedback "
    "cancelled any wind and no method fell short of the oracle"
)

#: ObjectLoc v1: the same Table 1 row on the batched Fetch physics.
_OBJECTLOC_V1 = dataclasses.replace(
    _FIRST_FAMILIES["ObjectLoc"],
    entry_point="shiftbench.envs.object_loc:ObjectLocV1Env",
    physics_entry_point="shiftbench.envs.object_loc:ObjectLocPhysics",
)
_OBJECTLOC_V1_CHANGES = (
    "the batched physics (every copy in mujoco.rollout, the native vector env): each env step starts the solver "
    "cold, the gripper's quaternion is MuJoCo's frame quaternion, and a reset reports no success"
)

#: BlockPush v1: the same Table 1 row on the batched Fetch physics.
_BLOCKPUSH_V1 = dataclasses.replace(
    _FIRST_FAMILIES["BlockPush"],
    entry_point="shiftbench.envs.block_push:BlockPushV1Env",
    physics_entry_point="shiftbench.envs.block_push:BlockPushPhysics",
)
_BLOCKPUSH_V1_CHANGES = (
    "the batched physics (every copy in mujoco.rollout, the native vector env): each env step starts the solver "
    "cold, and the gripper's displacement and the block's pose are read by MuJoCo's sensors"
)

#: Table 1, by family name: each family as its suites' current versions build it.
FAMILIES: dict[str, Family] = {
    **_FIRST_FAMILIES,
    "WindNav": _WINDNAV_V1,
    "ObjectLoc": _OBJECTLOC_V1,
    "BlockPush": _BLOCKPUSH_V1,
}


def _uniforms(edges: list[float]) -> list[Uniform]:
    """``U(0, e0), U(e0, e1), ...``: the test laws of Table 2 from their edges."""
    lows = [0.0, *edges[:-1]]
    return [Uniform(lo, hi) for lo, hi in zip(lows, edges, strict=True)]


def _suites() -> dict[str, tuple[Suite, ...]]:
    nav_tests = _uniforms([0.5, 0.55, 0.6, 0.65, 0.7])
    wind_tests = _uniforms([0.05, 0.06, 0.07, 0.08, 0.09])
    push_tests = _uniforms([0.5, 0.6, 0.7, 0.8, 0.9, 1.0])
    # (family, support, train law, test laws, theta_max): the rows of Table 2.
    rows: list[tuple[str, str, MagnitudeLaw, list[Uniform], float]] = [
        ("PointNav", "OOS", Uniform(0, 0.5), nav_tests, 2 * math.pi),
        ("PointNav", "IS", Exponential(5), nav_tests, 2 * math.pi),
        ("WheeledNav", "OOS", Uniform(0, 0.5), nav_tests, 2 * math.pi),
        ("WheeledNav", "IS", Exponential(5), nav_tests, 2 * math.pi),
        ("AntNav", "OOS", Uniform(0, 0.5), nav_tests, 2 * math.pi),
        ("AntNav", "IS", Exponential(5), nav_tests, 2 * math.pi),
        ("DenseAntNav", "IS", Exponential(5), nav_tests, 2 * math.pi),
        ("WindNav", "OOS", Uniform(0, 0.05), wind_tests, 2 * math.pi),
        ("WindNav", "IS", Exponential(40), wind_tests, 2 * math.pi),
        ("ObjectLoc", "OOS", Uniform(0, 0.1), _uniforms([0.1, 0.12, 0.14, 0.16, 0.18, 0.2]), 2 * math.pi),
        ("ObjectLoc", "IS", Exponential(20), _uniforms([0.1, 0.12, 0.14, 0.16, 0.18]), 2 * math.pi),
        ("BlockPush", "OOS", Uniform(0, 0.5), push_tests, math.pi / 2),
        ("BlockPush", "IS", Exponential(4), push_tests, math.pi / 2),
    ]
    out = {}
    for family, support, train, tests, theta_max in rows:
        s = Suite(
            family=_FIRST_FAMILIES[family],
            support=support,
            train=TaskDistribution(train, theta_max),
            tests=tuple(TaskDistribution(law, theta_max) for law in tests),
        )
        out[s.name] = (s,)
    for names, family, changes in (
        (("WindNav-OOS", "WindNav-IS"), _WINDNAV_V1, _WINDNAV_V1_CHANGES),
        (("ObjectLoc-OOS", "ObjectLoc-IS"), _OBJECTLOC_V1, _OBJECTLOC_V1_CHANGES),
        (("BlockPush-OOS", "BlockPush-IS"), _BLOCKPUSH_V1, _BLOCKPUSH_V1_CHANGES),
    ):
        for name in names:
            (v0,) = out[name]
            out[name] = (v0, dataclasses.replace(v0, family=family, version=1, changes=changes))
    return out


#: Every version of every suite, by name, oldest first.
_SUITES: dict[str, tuple[Suite, ...]] = _suites()

#: The fingerprint of every suite version ever released, by env ID. A change to a suite's laws, physics defaults
#: or tasks changes its fingerprint, and ``tests/shiftbench/test_suites.py`` fails until the suite's version is
#: bumped and the new version's fingerprint added here (the old ones stay: records measured on them name them).
PINNED_FINGERPRINTS: dict[str, str] = {
    "ShiftBench/PointNav-OOS-v0": "94b0af82926244fe",
    "ShiftBench/PointNav-IS-v0": "05d05acce7c1e1f2",
    "ShiftBench/WheeledNav-OOS-v0": "73a8d982ef96ae7b",
    "ShiftBench/WheeledNav-IS-v0": "666dbd0fc804800f",
    "ShiftBench/AntNav-OOS-v0": "4467acbff7e0c5ae",
    "ShiftBench/AntNav-IS-v0": "f9d9c01a94fc36bd",
    "ShiftBench/DenseAntNav-IS-v0": "63734a532d136a63",
    "ShiftBench/WindNav-OOS-v0": "816a015bea9f9929",
    "ShiftBench/WindNav-IS-v0": "d86d205225e28c47",
    "ShiftBench/WindNav-OOS-v1": "e5a9e06ed0f7526f",
    "ShiftBench/WindNav-IS-v1": "c08a88bb0fa7224e",
    "ShiftBench/ObjectLoc-OOS-v0": "b4509a60893486fe",
    "ShiftBench/ObjectLoc-IS-v0": "084728485febb895",
    "ShiftBench/ObjectLoc-OOS-v1": "03bfd15ef26aed94",
    "ShiftBench/ObjectLoc-IS-v1": "244b6259b8d12725",
    "ShiftBench/BlockPush-OOS-v0": "bef91119f44d43bb",
    "ShiftBench/BlockPush-IS-v0": "b57ffa7c4af865b2",
    "ShiftBench/BlockPush-OOS-v1": "30058fa0d4f950e9",
    "ShiftBench/BlockPush-IS-v1": "3d0e357994656814",
}


def suites(all_versions: bool = False) -> tuple[Suite, ...]:
    """Every suite of Table 2, MuJoCo ones included, in Table 2's order: the current version of each, or with
    ``all_versions`` every version (oldest first within a suite; the superseded ones stay registered)."""
    if all_versions:
        return tuple(s for versions in _SUITES.values() for s in versions)
    return tuple(versions[-1] for versions in _SUITES.values())


def suite(name: str) -> Suite:
    """The suite called ``name``: ``"WindNav-OOS"`` is its current version; ``"WindNav-OOS-v0"`` and the env ID
    ``"ShiftBench/WindNav-OOS-v0"`` name one version."""
    stem, version = _parse(name)
    if stem is None:
        names = ", ".join(f"{n} (versions {', '.join(str(s.version) for s in v)})" for n, v in _SUITES.items())
        raise ValueError(
            f"suite must be one of {names}, optionally as NAME-vN or ShiftBench/NAME-vN, got {describe(name)}"
        )
    versions = _SUITES[stem]
    if version is None:
        return versions[-1]
    for s in versions:
        if s.version == version:
            return s
    raise ValueError(f"suite {stem} has versions {', '.join(f'v{s.version}' for s in versions)}, got {describe(name)}")


def stored_path(parent: str | os.PathLike, suite_name: str, name: Callable[[str], str]) -> pathlib.Path:
    """Where a file or directory of suite ``suite_name`` lives under ``parent``: ``parent / name(versioned
    name)``, or, for a version 0 suite, ``parent / name(suite name)`` (what such files were called before suites
    had versions) when that one is there and the versioned one is not, so that it is found, resumed or replaced
    in place."""
    s = suite(suite_name)
    path, legacy = pathlib.Path(parent) / name(s.versioned_name), pathlib.Path(parent) / name(s.name)
    return legacy if s.version == 0 and legacy.exists() and not path.exists() else path


def stored_suite(name: str) -> Suite:
    """The suite a stored file (a run's ``config.json``, a record, a family's metadata) names: a versioned name
    is that version; a name without a version was written before suites had versions, so it is version 0."""
    stem, version = _parse(name)
    return suite(name if stem is None or version is not None else f"{stem}-v0")


def _parse(name: object) -> tuple[str | None, int | None]:
    """``(suite name, version or None)`` of ``"NAME"``, ``"NAME-vN"`` or ``"ShiftBench/NAME-vN"``; ``(None, None)``
    when it names no suite."""
    if not isinstance(name, str):
        return None, None
    key = name[len("ShiftBench/") :] if name.startswith("ShiftBench/") else name
    if key in _SUITES and not name.startswith("ShiftBench/"):
        return key, None
    stem, dash, version = key.rpartition("-v")
    if dash and stem in _SUITES and version.isdigit() and version == str(int(version)):
        return stem, int(version)
    return None, None
