"""The tasks members train on (Algorithm 3, step 7): imagined by a task model, or train tasks drawn from q_phi."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from baselines.scripted import Oracle
from diametr.imagined import make_imagined_envs, make_reweighted_envs, prior_sampler
from diametr.task_models import LatentPrior, StructuredRewardVAE


def test_reweighted_copies_play_the_train_tasks_their_sampler_draws():
    tasks = np.array([[0.1, 0.0], [0.0, 0.6], [-0.3, 0.3]])
    draws = iter([np.array([2, 0, 1, 2]), np.array([1, 1, 1, 1])])
    envs = make_reweighted_envs("PointNav-IS", 4, tasks, lambda n, rng: next(draws), seed=0)
    _, info = envs.reset(seed=0)
    assert (envs.draws == [2, 0, 1, 2]).all() and info["task"] == pytest.approx(tasks[[2, 0, 1, 2]])
    for _ in range(120):  # one meta-episode of k * H steps; the autoreset draws again
        envs.step(np.zeros((4, 2), dtype=np.float32))
    _, _, _, _, info = envs.step(np.zeros((4, 2), dtype=np.float32))
    assert (envs.draws == 1).all() and info["task"] == pytest.approx(np.tile(tasks[1], (4, 1)))
    with pytest.raises(ValueError, match=r"train_tasks must be a finite \(n_tasks, 2\) array"):
        make_reweighted_envs("PointNav-IS", 2, np.zeros((3, 3)), lambda n, rng: np.zeros(n, dtype=int))
    with pytest.raises(ValueError, match="sampler must return"):
        make_reweighted_envs("PointNav-IS", 2, tasks, lambda n, rng: np.zeros(n)).reset(seed=0)


class FixedGoal(torch.nn.Module):
    """A reward model whose decoder ignores z and puts every imagined target at (0.6, 0)."""

    latent_dim = 16

    def latent_goal(self, z):
        return torch.tensor([[0.6, 0.0]]).expand(len(z), 2)

    def latent_reward(self, states, z):
        return torch.exp(-((states - self.latent_goal(z)) ** 2).sum(-1) / 0.1**2)


def test_imagined_copies_get_the_models_reward_and_real_copies_the_envs():
    envs = make_imagined_envs("PointNav-OOS", 4, FixedGoal(), prior_sampler(16), imagined_fraction=0.5, seed=3)
    assert envs.imagined.tolist() == [True, True, False, False]
    obs, info = envs.reset(seed=0)
    assert np.allclose(info["task"][:2], [0.6, 0.0])  # the imagined target, for infos
    real_tasks = info["task"][2:].copy()
    agent = Oracle("PointNav-OOS")
    agent.tell(np.concatenate([info["task"][:2], real_tasks]))
    agent.reset(4)
    rewards = []
    for _ in range(59):  # the first inner episode (its last step restarts the position)
        obs, reward, *_ = envs.step(agent.act(obs))
        rewards.append(reward)
        pos = obs[:, :2]
        expected = np.exp(-((pos[:2] - [0.6, 0.0]) ** 2).sum(-1) / 0.01)
        assert np.allclose(reward[:2], expected, atol=1e-5)  # the model's reward, on the real dynamics
        assert np.allclose(obs[:2, 4], reward[:2], atol=1e-5)  # and the meta-observation carries it
        assert set(np.unique(reward[2:])) <= {0.0, 1.0}  # real copies: the env's sparse reward
    assert np.array(rewards)[-10:, :2].min() > 0.9  # the oracle told the imagined target sits on it
    assert envs.latents[:2].any(axis=1).all() and not envs.latents[2:].any()  # real copies have no latent


def test_imagined_copies_of_a_mujoco_suite_are_paid_on_its_reward_entries_by_the_real_physics():
    """WheeledNav: the model's reward on the chassis' (x, y), the first 2 of 12 observed numbers, as MuJoCo moves
    it; the physics' thread pool outlives the one-copy env the member's env is built from."""
    envs = make_imagined_envs("WheeledNav-OOS", 2, FixedGoal(), prior_sampler(16), imagined_fraction=0.5, seed=3)
    obs, info = envs.reset(seed=0)
    assert obs.shape == (2, 16) and np.allclose(info["task"][0], [0.6, 0.0])
    agent = Oracle("WheeledNav-OOS")
    agent.tell(info["task"])
    agent.reset(2)
    rewards = []
    for _ in range(59):
        obs, reward, *_ = envs.step(agent.act(obs))
        expected = np.exp(-((obs[0, :2] - [0.6, 0.0]) ** 2).sum() / 0.01)
        assert reward[0] == pytest.approx(expected, abs=1e-5) and obs[0, 14] == pytest.approx(reward[0], abs=1e-5)
        assert reward[1] in (0.0, 1.0)  # the real copy: the env's sparse reward
        rewards.append(reward[0])
    assert min(rewards[-10:]) > np.exp(-1)  # the oracle stops the chassis within 0.1 m of the imagined target
    envs.close()


class FixedGoal3(FixedGoal):
    """FixedGoal in a 3-D reward space (ObjectLoc's gripper position), the target 10 cm past the gripper's start."""

    def latent_goal(self, z):
        return torch.tensor([[1.449, 0.749, 0.416]]).expand(len(z), 3)


def test_the_fetch_families_play_imagined_and_reweighted_tasks_where_their_physics_puts_them():
    """ObjectLoc: an imagined copy is paid by the model on the gripper's position, its cube parked off the table
    (no real cube is of an imagined task); a reweighted copy's cube starts where its drawn train task puts it, in
    every inner episode. BlockPush: an imagined copy's task is the decoded target's."""
    from shiftbench.envs.object_loc import PARKED

    envs = make_imagined_envs("ObjectLoc-OOS", 2, FixedGoal3(), prior_sampler(16), imagined_fraction=0.5, seed=3)
    physics = envs.physics
    obs, info = envs.reset(seed=0)
    assert np.allclose(info["task"][0], PARKED) and not np.allclose(info["task"][1], PARKED)
    cube = physics.qpos(envs._state)[:, physics._cube - 1 : physics._cube + 1]
    assert cube[0] == pytest.approx(physics.initial_grip[:2] + PARKED) and cube[0, 1] > 1.10  # past the table's edge
    goal = np.array([1.449, 0.749, 0.416])
    for _ in range(15):  # straight at the imagined target (10 cm in +x), slowing down on it
        action = np.zeros((2, 6), dtype=np.float32)
        action[0, :3] = np.clip((goal - obs[0, :3]) / 0.05, -1.0, 1.0)
        obs, reward, *_ = envs.step(action)
        expected = np.exp(-((obs[0, :3] - [1.449, 0.749, 0.416]) ** 2).sum() / 0.01)
        assert reward[0] == pytest.approx(expected, abs=1e-5) and reward[1] in (0.0, 1.0)
    assert reward[0] > 0.5  # arrived; no cube was in the way
    envs.close()

    tasks = np.array([[0.08, 0.0], [0.0, -0.09]])
    reweighted = make_reweighted_envs("ObjectLoc-IS", 2, tasks, lambda n, rng: np.array([1, 0]), seed=0)
    physics = reweighted.physics
    reweighted.reset(seed=0)
    for _ in range(2):  # the start of each inner episode
        cube = physics.qpos(reweighted._state)[:, physics._cube - 1 : physics._cube + 1]
        assert cube == pytest.approx(physics.initial_grip[:2] + tasks[[1, 0]])
        for _ in range(50):
            reweighted.step(np.zeros((2, 6), dtype=np.float32))
    reweighted.close()

    class BlockGoal(FixedGoal):
        def latent_goal(self, z):
            return torch.tensor([[1.30, 0.75]]).expand(len(z), 2)  # BLOCK_START + 0.3 * (0.5, 0.5)

    pushes = make_imagined_envs("BlockPush-OOS", 1, BlockGoal(), prior_sampler(16), imagined_fraction=1.0, seed=0)
    _, info = pushes.reset(seed=0)
    assert info["task"][0] == pytest.approx([0.5, 0.5])
    pushes.close()


def test_binary_imagined_rewards_are_the_models_reward_thresholded_at_its_success():
    envs = make_imagined_envs("PointNav-OOS", 4, FixedGoal(), prior_sampler(16), 0.5, seed=3, binary_reward=True)
    obs, info = envs.reset(seed=0)
    agent = Oracle("PointNav-OOS")
    agent.tell(info["task"])
    agent.reset(4)
    seen = []
    for _ in range(59):
        obs, reward, _, _, info = envs.step(agent.act(obs))
        predicted = np.exp(-((obs[:2, :2] - [0.6, 0.0]) ** 2).sum(-1) / 0.01)
        assert np.array_equal(reward[:2], (predicted >= 0.5).astype(float))  # 1 exactly where r_hat >= 0.5
        assert np.array_equal(obs[:2, 4], reward[:2])  # and the meta-observation carries the 0/1 reward
        seen.append(predicted)
    seen = np.array(seen)
    assert ((seen > 0.01) & (seen < 0.5)).any() and (seen >= 0.5).any()  # the path crosses both sides


def test_latents_come_from_the_sampler_per_meta_episode():
    model = StructuredRewardVAE(hidden=(8,), init_log_sigma=np.log(0.15))
    calls = []

    def sampler(n, rng):
        calls.append(n)
        return np.full((n, 16), float(len(calls)), dtype=np.float32)

    envs = make_imagined_envs("PointNav-OOS", 3, model, sampler, imagined_fraction=1.0)
    envs.reset(seed=0)
    assert calls == [3] and (envs.latents == 1.0).all()
    obs, reward, *_ = envs.step(np.full((3, 2), 0.5, np.float32))
    with torch.no_grad():  # the env decodes once per meta-episode; the reward is still the model's for z
        expected = model.latent_reward(torch.from_numpy(obs[:, :2]), torch.from_numpy(envs.latents)).numpy()
    assert np.allclose(reward, expected, atol=1e-6)
    with torch.no_grad():
        goal = model.latent_goal(torch.ones(1, 16)).numpy()[0]
    for _ in range(119):  # the rest of the meta-episode of k * H steps, then the autoreset draws new latents
        _, _, terminated, truncated, info = envs.step(np.zeros((3, 2), np.float32))
    assert (terminated | truncated).all() and (envs.latents == 1.0).all()
    assert np.allclose(info["task"][0], goal, atol=1e-6)
    envs.step(np.zeros((3, 2), np.float32))
    assert calls == [3, 3] and (envs.latents == 2.0).all()
    with pytest.raises(ValueError, match="imagined_fraction must lie in"):
        make_imagined_envs("PointNav-OOS", 3, model, sampler, imagined_fraction=1.5)


class KnownDynamics(torch.nn.Module):
    """A dynamics model (appendix A.2) with ``p_dyn(s, a) = s + 0.2 a`` (WindNav's own) and ``W z = z[:2] / 10``."""

    latent_dim = 16

    def __init__(self):
        super().__init__()
        self.W = torch.nn.Linear(16, 2, bias=False)
        with torch.no_grad():
            self.W.weight.zero_()
            self.W.weight[0, 0] = self.W.weight[1, 1] = 0.1

    def dynamics(self, sa):
        return sa[:, :2] + 0.2 * sa[:, 2:]


class KnownInertialDynamics(torch.nn.Module):
    """WindNav v1's own dynamics as a model: ``p_dyn([p, v], a) = [p + 0.8 v + 0.15 a, 0.8 v + 0.15 a]`` and
    ``W z = [z[:2], z[:2]] / 10`` (the wind pushes the velocity, and so the position)."""

    latent_dim = 16

    def __init__(self):
        super().__init__()
        self.W = torch.nn.Linear(16, 4, bias=False)
        with torch.no_grad():
            self.W.weight.zero_()
            self.W.weight[0, 0] = self.W.weight[1, 1] = self.W.weight[2, 0] = self.W.weight[3, 1] = 0.1

    def dynamics(self, sa):
        velocity = 0.8 * sa[:, 2:4] + 0.15 * sa[:, 4:]
        return torch.cat([sa[:, :2] + velocity, velocity], dim=1)


def test_imagined_inertial_copies_keep_the_velocity_the_model_gives_and_match_the_real_physics():
    z = np.zeros((2, 16), dtype=np.float32)
    z[:, :2] = [0.5, -0.3]  # the imagined wind (0.05, -0.03)
    envs = make_imagined_envs("WindNav-OOS-v1", 4, KnownInertialDynamics(), lambda n, rng: z[:n], 0.5, seed=0)
    real = gym.make_vec("ShiftBench/WindNav-OOS-v1", num_envs=2, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    real.reset(seed=0, options={"task": np.tile([0.05, -0.03], (2, 1))})
    rng = np.random.default_rng(0)
    for _ in range(8):  # the model is the physics: imagined copies move as real ones in the imagined wind
        action = rng.uniform(-1, 1, (2, 2)).astype(np.float32)
        obs, *_ = envs.step(np.vstack([action, action]))
        expected, *_ = real.step(action)
        assert obs[:2, :2] == pytest.approx(expected[:, :2], abs=1e-5)
    assert envs.unwrapped._state[:2, 2:] == pytest.approx(real.unwrapped._state[:, 2:], abs=1e-5)


def test_imagined_dynamics_copies_move_by_the_model_and_earn_the_real_reward():
    z = np.zeros((2, 16), dtype=np.float32)
    z[:, :2] = [0.5, -0.3]  # the imagined wind W z = (0.05, -0.03)
    envs = make_imagined_envs("WindNav-OOS-v0", 4, KnownDynamics(), lambda n, rng: z[:n], 0.5, seed=0)
    assert envs.moves
    _, info = envs.reset(seed=0)
    assert info["task"][:2] == pytest.approx(np.tile([0.05, -0.03], (2, 1)), abs=1e-6)  # the imagined wind
    real_wind = info["task"][2:].copy()
    action = np.full((4, 2), 0.5, dtype=np.float32)
    obs, reward, *_ = envs.step(action)
    assert obs[:2, :2] == pytest.approx(np.tile([0.1 + 0.05, 0.1 - 0.03], (2, 1)), abs=1e-6)
    assert obs[2:, :2] == pytest.approx(0.1 + real_wind, abs=1e-6)  # real copies: the real wind
    target = np.array([1.0, 1.0]) / np.sqrt(2.0)
    state = np.zeros((4, 2))
    state[:2] = obs[:2, :2]
    for _ in range(30):  # walk the imagined copies onto the target: the real reward pays there
        step = np.clip((target - state[:2] - [0.05, -0.03]) / 0.2, -1, 1)
        obs, reward, terminated, truncated, _ = envs.step(np.vstack([step, np.zeros((2, 2))]).astype(np.float32))
        if terminated.any() or truncated.any():
            break
        state[:2] = obs[:2, :2]
        if np.hypot(*(state[0] - target)) <= 0.1:
            assert reward[0] == 1.0
            break
    else:
        pytest.fail("the imagined copy never reached the target")


def test_imagined_copies_play_the_latents_their_prior_maps_the_draws_to():
    """A member's ``q_phi`` draws ``u``; the task is ``z = prior(u)``: its wind ``W z``, while ``draws`` (what the
    adversary's update takes) stay ``u``."""
    u = np.zeros((2, 16), dtype=np.float32)
    u[:, :2] = [1.0, -1.0]
    scale = np.eye(16)
    scale[:2, :2] = [[0.2, 0.0], [0.1, 0.3]]
    mean = np.zeros(16)
    mean[:2] = [0.1, 0.2]
    prior = LatentPrior(mean, scale)
    envs = make_imagined_envs("WindNav-OOS-v0", 2, KnownDynamics(), lambda n, rng: u[:n], 1.0, seed=0, prior=prior)
    _, info = envs.reset(seed=0)
    z = mean[:2] + scale[:2, :2] @ [1.0, -1.0]  # (0.3, 0.0)
    assert np.array_equal(envs.draws, u) and envs.task_latents[:, :2] == pytest.approx(np.tile(z, (2, 1)))
    assert info["task"] == pytest.approx(np.tile(z / 10, (2, 1)), abs=1e-6)  # the imagined wind W z
    obs, *_ = envs.step(np.zeros((2, 2), dtype=np.float32))
    assert obs[:, :2] == pytest.approx(np.tile(z / 10, (2, 1)), abs=1e-6)  # and it moves the copies
    with pytest.raises(ValueError, match="prior must be over the model's 16 latent dims, got 2"):
        make_imagined_envs("WindNav-OOS-v0", 2, KnownDynamics(), prior_sampler(16), 1.0, prior=LatentPrior.standard(2))
