"""What each member of a DiAMetR family does alone: its score on every split, and where its q_phi sends the targets.

    python benchmarks/family_members.py reproduce/runs/diametr-PointNav-OOS-seed*

For each family directory this prints one row per member (epsilon): the member's mean score (eq. 14) on each
split's 100 held-out tasks, deterministic and without test-time selection (so the rows show what Thompson sampling
chooses between, and whether the members trade train performance for robustness, Fig. 9), the KL its adversary
reached, and for a reward model (appendix A.1) the radius quantiles of the targets ``r^h_omega(z)`` decoded from
4,000 draws ``z ~ q_phi``, as tasks (the physics' ``goal_tasks``: the target's offset from the start in the
suite's task units, ObjectLoc's from the gripper's start, BlockPush's scaled), with the share that falls on the suite's
test rings (test-1's lowest radius to the last split's highest; PointNav-OOS: 0.5 to 0.7) and beyond.
With several directories, a last table gives the mean over them.

For a dynamics model (appendix A.2, WindNav), the imagined task of ``z`` is the additive term ``W z`` of eq. 12,
which has no wind units of its own. So the oracle (told the wind) first plays :data:`WIND_TASKS` fresh tasks of
every split (seed 100), the encoder reads each trajectory (``E[z | trajectory]``), and an affine map
``W E[z] = A w + c`` from the true wind ``w`` is fitted by least squares on the train split's trajectories; a first
table says how the encoder reads each split's real winds through that map (the median of ``|w_hat| / |w|`` and of
the cosine between them, and the share of the spread of ``W E[z]`` the map explains), and each member's row gives
the winds its ``q_phi`` imagines, ``w = A^+ (W z - c)`` for 4,000 draws: the quantiles of their strength, the
share in WindNav's test rings (0.05 to 0.09) and beyond, and the share of ``|W z - c|^2`` off the map's range (a
push no real wind gives). ``--winds`` prints only that, without scoring the members, from each finished member's
``member.json``: it reads a family whose build is still under way. The map is affine in ``w``, so it reads any
smooth encoder well over winds this small: the first table checks the encoder, the imagined winds are the finding.

``--directions`` adds, per member and shifted split, how direction-bound it is: the largest difference of its mean
score between two opposite half-planes of targets (over 16 orientations), and its mean score on the half-plane
toward its final ``q_phi``'s mean target and on the one away from it (a member trained against a ``q_phi`` whose
mean moved learns some directions better than others).

``--touches`` adds, per member, how its first inner episode earns its 0/1 reward on the train split's held-out
tasks (ObjectLoc: touching the cube): the share of tasks paid at all, and on those the median step of the first
paid step, the mean paid steps and the mean number of separate paid runs (a run that ends before the episode does
is contact lost: on ObjectLoc a cube pushed away), and where the reward space has a third entry (ObjectLoc's
gripper height) the median over steps of its rise above the start. The last step's reward is not in the trace and
is not counted.

``--thompson R`` adds, per split, the epsilon that Thompson sampling settles on when it is run ``R`` times with
the appendix's budget (10 x 25 meta-episodes) over these members, each pull's score drawn (with replacement) from
the chosen member's held-out scores: what the selection would choose in expectation over its own randomness,
where ``shiftbench reproduce`` runs it once per seed (Fig. 19).
"""

from __future__ import annotations

import argparse
import pathlib

import gymnasium as gym
import numpy as np
import torch

import shiftbench
from baselines.agent import run_heldout
from diametr.family import DATASET, TASK_MODEL, load_family
from diametr.selection import ThompsonSampling, run_selection
from diametr.task_fit import imagined_prior, latent_summary, load_task_model, reward_dims
from diametr.task_models import LatentPrior

WIND_RING = (0.05, 0.09)  # the wind strengths of WindNav's test-1..4 (ENVIRONMENTS.md)
#: Tasks per split the oracle plays to read the dynamics model's latent in wind units.
WIND_TASKS = 400


def latents(q_phi: dict, prior: LatentPrior, n: int = 4000, seed: int = 0) -> np.ndarray:
    """The task latents ``z = prior(u)`` of ``n`` draws ``u ~ q_phi`` (a member's ``q_phi``: ``mu``, ``sigma``),
    ``(n, L)`` float32."""
    mu, sigma = np.asarray(q_phi["mu"]), np.asarray(q_phi["sigma"])
    return prior(mu + sigma * np.random.default_rng(seed).standard_normal((n, len(mu))))


def test_rings(suite: str) -> tuple[float, float]:
    """The task radii that ``suite``'s shifted splits span: test-1's lowest to the last split's highest."""
    s = shiftbench.suite(suite)
    return s.split("test-1").magnitude.lo, s.split(s.split_names[-1]).magnitude.hi


def target_radii(model, q_phi: dict, prior: LatentPrior, physics) -> np.ndarray | None:
    """Radii (task units) of the tasks (``physics.goal_tasks``) of the targets the reward model decodes from
    :func:`latents`; ``None`` without a decoder."""
    if not hasattr(model, "latent_goal") or not q_phi or "mu" not in q_phi:
        return None
    z = latents(q_phi, prior)
    with torch.no_grad():
        goals = model.latent_goal(torch.as_tensor(z, dtype=torch.float32)).numpy()
    return np.linalg.norm(physics.goal_tasks(goals), axis=1)


class WindMap:
    """The affine map ``W E[z | trajectory] = A w + c`` from a real wind ``w`` to a dynamics model's additive term
    (see the module docstring), fitted on the oracle's trajectories on the train split of ``suite``."""

    def __init__(self, model, suite: str, seed: int = 100) -> None:
        self.model, self.suite = model, suite
        s = shiftbench.suite(suite)
        splits = s.split_names
        self.reads = {split: self._read(split, np.random.default_rng(seed + i)) for i, split in enumerate(splits)}
        winds, shifts = self.reads["train"]
        x = np.concatenate([winds, np.ones((len(winds), 1))], axis=1)
        coef, *_ = np.linalg.lstsq(x, shifts, rcond=None)
        self.A, self.c = coef[:2].T, coef[2]  # (state_dim, 2), (state_dim,)
        self.explained = 1.0 - ((x @ coef - shifts) ** 2).sum() / ((shifts - shifts.mean(0)) ** 2).sum()

    def _read(self, split: str, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """The true winds ``(n, 2)`` of fresh tasks of ``split`` and ``W E[z]`` ``(n, state_dim)`` of the oracle's
        trajectories on them."""
        import gymnasium as gym

        from baselines.agent import run_meta_episodes
        from baselines.scripted import Oracle
        from diametr.task_fit import observed_states

        s = shiftbench.suite(self.suite)
        winds = s.split(split).sample(rng, WIND_TASKS)
        envs = gym.make_vec(s.env_id, num_envs=len(winds), vectorization_mode="vector_entry_point", split=split)
        try:
            seen = run_meta_episodes(Oracle(self.suite), envs, winds, seed=0, trace=True).observations
        finally:
            envs.close()
        seen = seen.transpose(1, 0, 2)  # (n, T, meta_obs_dim): position, previous action, reward, flag
        states = observed_states(self.suite, np.ascontiguousarray(seen[:, :, :2], dtype=np.float64))
        actions = np.concatenate([seen[:, 1:, 2:4], np.zeros_like(seen[:, :1, 2:4])], axis=1)
        with torch.no_grad():
            z = self.model.posterior_mean(torch.from_numpy(states), torch.from_numpy(actions))
            return winds, self.model.W(z).double().numpy()

    def winds(self, shifts: np.ndarray) -> np.ndarray:
        """The winds ``(n, 2)`` that additive terms ``W z`` ``(n, state_dim)`` stand for: ``A^+ (W z - c)``."""
        return (shifts - self.c) @ np.linalg.pinv(self.A).T

    def imagined(self, q_phi: dict, prior: LatentPrior) -> tuple[np.ndarray, float]:
        """Strengths ``|w|`` of the winds of :func:`latents` ``z``, ``(n,)``, and the share of ``|W z - c|^2``
        that no wind stands for (off the map's range: a push on the state that no real wind gives)."""
        z = latents(q_phi, prior)
        with torch.no_grad():
            shifts = self.model.W(torch.as_tensor(z, dtype=torch.float32)).double().numpy()
        winds = self.winds(shifts)
        off = shifts - self.c - winds @ self.A.T
        return np.linalg.norm(winds, axis=1), float((off**2).sum() / ((shifts - self.c) ** 2).sum())

    def describe(self, q_phi: dict, prior: LatentPrior) -> str:
        """One line on the winds ``q_phi`` imagines (:meth:`imagined`): their strength's quantiles, the shares below,
        on and beyond WindNav's test rings, and the share of the push that no wind gives."""
        strength, off = self.imagined(q_phi, prior)
        q = np.quantile(strength, [0.1, 0.5, 0.9, 0.99])
        below, beyond = np.mean(strength < WIND_RING[0]), np.mean(strength >= WIND_RING[1])
        return (
            f"wind q10/q50/q90/q99 {'/'.join(f'{v:.3f}' for v in q)}; below the rings {below:.2f}, on them "
            f"{1 - below - beyond:.2f}, beyond {beyond:.2f}; off the winds {off:.2f}"
        )

    def table(self) -> str:
        """Markdown: per split, how the encoder reads the oracle's trajectories through the map."""
        lines = [
            f"How the dynamics model reads real winds (oracle trajectories, {WIND_TASKS} tasks a split; map fitted "
            f"on train, explaining {self.explained:.2f} of the spread of W E[z] there):\n",
            "| split | median true |w| | median read |w_hat| | median |w_hat| / |w| | median cosine |",
            "|---|---|---|---|---|",
        ]
        for split, (winds, shifts) in self.reads.items():
            read = self.winds(shifts)
            true, strength = np.linalg.norm(winds, axis=1), np.linalg.norm(read, axis=1)
            cosine = (read * winds).sum(1) / np.maximum(true * strength, 1e-12)
            lines.append(
                f"| {split} | {np.median(true):.3f} | {np.median(strength):.3f} | "
                f"{np.median(strength / np.maximum(true, 1e-12)):.2f} | {np.median(cosine):.2f} |"
            )
        return "\n".join(lines)


def half_plane_gap(scores: np.ndarray, tasks: np.ndarray, n: int = 16) -> tuple[float, float]:
    """The largest ``mean(scores toward theta) - mean(scores away)`` over ``n`` orientations ``theta`` of a
    half-plane through the origin, and its ``theta`` (radians); tasks ``(N, 2)``, scores ``(N,)``."""
    angles = np.arctan2(tasks[:, 1], tasks[:, 0])
    best = (-np.inf, 0.0)
    for theta in np.linspace(0, 2 * np.pi, n, endpoint=False):
        toward = np.cos(angles - theta) > 0
        if toward.any() and (~toward).any():
            best = max(best, (float(scores[toward].mean() - scores[~toward].mean()), float(theta)))
    return best


def toward_and_away(
    scores: np.ndarray, tasks: np.ndarray, model, q_phi: dict, prior: LatentPrior
) -> tuple[float, float] | None:
    """Mean score on the half-plane toward the mean target decoded from ``q_phi`` and on the other half."""
    if model is None or not q_phi or "mu" not in q_phi:
        return None
    z = latents(q_phi, prior)
    with torch.no_grad():
        goal = model.latent_goal(torch.as_tensor(z, dtype=torch.float32)).numpy()[:, :2].mean(axis=0)
    toward = tasks @ goal > 0
    return float(scores[toward].mean()), float(scores[~toward].mean())


def settled_epsilons(epsilons: list[float], scores: list[np.ndarray], repeats: int, seed: int = 0) -> np.ndarray:
    """The epsilon Thompson sampling settles on in each of ``repeats`` selections (appendix C, 10 x 25 pulls), a
    pull of member ``i`` scoring a draw from ``scores[i]`` (its held-out scores); ``(repeats,)``."""
    rng = np.random.default_rng(seed)

    def pull(arms: np.ndarray) -> np.ndarray:
        return np.array([rng.choice(scores[a]) for a in arms])

    chosen = [run_selection(ThompsonSampling(len(epsilons), seed=seed + r), pull).chosen for r in range(repeats)]
    return np.asarray(epsilons)[chosen]


def first_episode_touches(agent, suite: str) -> str:
    """``--touches``' summary of ``agent``'s first inner episode on ``suite``'s held-out train tasks (see the module
    docstring), from the rewards its meta-observations carry (``prev_reward``, the entry before the flag)."""
    s = shiftbench.suite(suite)
    seen = run_heldout(agent, suite, "train", trace=True).observations  # (T, n, meta_obs_dim)
    paid = seen[1 : s.family.horizon, :, -2].T > 0  # (n, H - 1): the reward of steps 0 .. H - 2
    touched = paid.any(axis=1)
    if not touched.any():
        return "train ep 1: never paid"
    first = paid[touched].argmax(axis=1)
    runs = (np.diff(paid[touched].astype(int), axis=1, prepend=0) == 1).sum(axis=1)
    summary = (
        f"train ep 1: paid on {touched.mean():.2f}, first paid step (median) {np.median(first):.0f}, "
        f"paid steps {paid[touched].sum(axis=1).mean():.1f}, paid runs {runs.mean():.2f}"
    )
    dims = reward_dims(s.versioned_name)
    if len(dims) == 3:  # a reward space with a height (ObjectLoc's gripper): how far above its start it moves
        rise = np.median(seen[: s.family.horizon, :, dims[2]] - seen[0, :, dims[2]])
        summary += f", height above the start (median over steps) {100 * rise:.1f} cm"
    return summary


def member_rows(
    directory: pathlib.Path, directions: bool = False, touches: bool = False
) -> tuple[list[str], list[tuple[float, list[np.ndarray], str]]]:
    family = load_family(directory)
    splits = list(shiftbench.suite(family.suite).split_names)
    model, saved = load_task_model(directory) if (directory / TASK_MODEL).is_file() else (None, None)
    at_prior = {"mu": [0.0] * getattr(model, "latent_dim", 0), "sigma": [1.0] * getattr(model, "latent_dim", 0)}
    prior = None if saved is None else imagined_prior(saved)
    wind_map = WindMap(model, family.suite) if hasattr(model, "W") else None
    if wind_map is not None:
        print(f"\n### {directory}: the dynamics model\n\n{wind_map.table()}")
    ring = test_rings(family.suite)
    envs = gym.make_vec(shiftbench.suite(family.suite).env_id, num_envs=1, vectorization_mode="vector_entry_point")
    physics = envs.physics
    envs.close()
    rows = []
    for epsilon, agent, member in zip(family.epsilons, family.agents, family.meta["members"], strict=True):
        scores = [run_heldout(agent, family.suite, split).scores for split in splits]
        radii = None if model is None else target_radii(model, member["q_phi"] or at_prior, prior, physics)
        extra = f"KL {member['kl']:.2f}"
        if radii is not None:
            q50, q90, q99 = np.quantile(radii, [0.5, 0.9, 0.99])
            on_ring = np.mean((radii >= ring[0]) & (radii < ring[1]))
            extra += f"; radius q50/q90/q99 {q50:.2f}/{q90:.2f}/{q99:.2f}, on the rings {on_ring:.2f}, "
            extra += f"beyond {np.mean(radii >= ring[1]):.2f}"
        if wind_map is not None:
            extra += "; " + wind_map.describe(member["q_phi"] or at_prior, prior)
        if touches:
            extra += "; " + first_episode_touches(agent, family.suite)
        if directions:
            for split, split_scores in zip(splits, scores, strict=True):
                if split in ("test-3", "test-4"):
                    tasks = shiftbench.suite(family.suite).heldout_tasks(split)
                    gap, theta = half_plane_gap(split_scores, tasks)
                    extra += f"; {split}: half-plane gap {gap:.1f} at {np.degrees(theta):.0f} deg"
                    sides = toward_and_away(split_scores, tasks, model, member["q_phi"], prior)
                    if sides is not None:
                        extra += f", toward / away from q_phi {sides[0]:.1f} / {sides[1]:.1f}"
        rows.append((epsilon, scores, extra))
    return splits, rows


def imagined_winds(directory: pathlib.Path) -> None:
    """``--winds``: the dynamics model's reading of real winds, and the winds each finished member's ``q_phi``
    imagines (``member.json``), without loading the family or scoring its members."""
    import json

    model, saved = load_task_model(directory)
    if not hasattr(model, "W"):
        raise SystemExit(f"{directory}: its task model is not a dynamics model (appendix A.2)")
    suite = json.loads((directory / "run.json").read_text())["suite"]
    wind_map = WindMap(model, shiftbench.suite(suite).versioned_name)
    print(f"\n### {directory}: the dynamics model\n\n{wind_map.table()}\n")
    print("| epsilon | KL | imagined winds |\n|---|---|---|")
    at_prior, prior = {"mu": [0.0] * model.latent_dim, "sigma": [1.0] * model.latent_dim}, imagined_prior(saved)
    if (directory / DATASET).is_file():  # what the aggregate posterior of the family's train trajectories imagines
        with np.load(directory / DATASET) as f:
            _, aggregate = latent_summary(model, {k: f[k] for k in f.files}, suite, "dynamics")
        print(f"| the aggregate posterior | 0 | {wind_map.describe(at_prior, aggregate)} |")
    members = [json.loads(p.read_text()) for p in (directory / "members").glob("*/member.json")]
    for member in sorted(members, key=lambda m: m["epsilon"]):
        winds = wind_map.describe(member["q_phi"] or at_prior, prior)
        print(f"| {member['epsilon']:g} | {member['kl']:.2f} | {winds} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("families", nargs="+", type=pathlib.Path, help="family directories")
    parser.add_argument(
        "--thompson", type=int, default=0, metavar="R", help="also run Thompson sampling R times per split"
    )
    parser.add_argument("--directions", action="store_true", help="also how direction-bound each member is")
    parser.add_argument("--winds", action="store_true", help="only the winds a dynamics model's members imagine")
    parser.add_argument("--touches", action="store_true", help="also how each member's first episode is paid")
    args = parser.parse_args()
    if args.thompson < 0:
        parser.error(f"--thompson must be >= 0, got {args.thompson}")
    torch.set_num_threads(1)
    if args.winds:
        for directory in args.families:
            imagined_winds(directory)
        return
    tables, settled = {}, {}
    for directory in args.families:
        splits, rows = member_rows(directory, args.directions, args.touches)
        tables[directory] = rows
        print(
            f"\n### {directory}\n\n| epsilon | "
            + " | ".join(splits)
            + " | q_phi |\n"
            + "|---" * (len(splits) + 2)
            + "|"
        )
        for epsilon, scores, extra in rows:
            print(f"| {epsilon:g} | " + " | ".join(f"{s.mean():.1f}" for s in scores) + f" | {extra} |")
        if args.thompson:
            epsilons = [row[0] for row in rows]
            settled[directory] = [
                settled_epsilons(epsilons, [row[1][j] for row in rows], args.thompson) for j in range(len(splits))
            ]
            print(f"| Thompson settles on (mean of {args.thompson}) | ", end="")
            print(" | ".join(f"{e.mean():.2f}" for e in settled[directory]) + " | |")
    if len(tables) > 1:
        by_epsilon: dict[float, list[list[float]]] = {}
        for rows in tables.values():
            for epsilon, scores, _ in rows:
                by_epsilon.setdefault(epsilon, []).append([float(s.mean()) for s in scores])
        print(f"\n### mean over {len(tables)} families\n\n| epsilon | n | " + " | ".join(splits) + " |")
        print("|---" * (len(splits) + 2) + "|")
        for epsilon in sorted(by_epsilon):
            mean = np.mean(by_epsilon[epsilon], axis=0)
            print(f"| {epsilon:g} | {len(by_epsilon[epsilon])} | " + " | ".join(f"{s:.1f}" for s in mean) + " |")
        if settled:
            mean = np.mean([[e.mean() for e in per_split] for per_split in settled.values()], axis=0)
            print(
                f"| Thompson settles on | {len(settled)} x {args.thompson} | "
                + " | ".join(f"{e:.2f}" for e in mean)
                + " |"
            )


if __name__ == "__main__":
    main()
