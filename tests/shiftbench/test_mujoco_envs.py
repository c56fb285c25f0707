"""The MuJoCo families (Ant, WheeledNav, BlockPush, ObjectLoc): rewards where the docstrings put them, what a flip does,
vector envs, frames."""

import os

import gymnasium as gym
import numpy as np
import pytest

import shiftbench

ANT = ["ShiftBench/AntNav-OOS-v0", "ShiftBench/AntNav-IS-v0", "ShiftBench/DenseAntNav-IS-v0"]
MUJOCO_FAMILIES = ("WheeledNav", "AntNav", "DenseAntNav", "ObjectLoc", "BlockPush")
MUJOCO = [s.env_id for s in shiftbench.suites(all_versions=True) if s.family.name in MUJOCO_FAMILIES]


def place(env, xy, upside_down=False):
    """Put the Ant's torso at ``xy`` (metres), at rest; upside down if asked."""
    unwrapped = env.unwrapped
    qpos, qvel = unwrapped.model.qpos0.copy(), np.zeros(unwrapped.model.nv)
    qpos[:2] = xy
    if upside_down:
        qpos[3:7] = [0.0, 1.0, 0.0, 0.0]  # half a turn about x
    unwrapped.set_state(qpos, qvel)


def test_sparse_reward_pays_within_the_goal_radius_and_dense_is_minus_the_distance():
    sparse = gym.make("ShiftBench/AntNav-OOS-v0", meta_episode=False)
    sparse.reset(seed=0, options={"task": [0.4, 0.3]})
    place(sparse, [0.4, 0.3])
    _, reward, terminated, _, info = sparse.step(np.zeros(8))
    assert reward == 1.0 and info["is_success"] and not terminated and not info["flipped"]
    place(sparse, [-0.5, 0.0])
    _, reward, _, _, info = sparse.step(np.zeros(8))
    assert reward == 0.0 and not info["is_success"]

    dense = gym.make("ShiftBench/DenseAntNav-IS-v0", meta_episode=False)
    dense.reset(seed=0, options={"task": [0.4, 0.3]})
    place(dense, [-0.5, 0.0])
    obs, reward, *_ = dense.step(np.zeros(8))
    assert reward == pytest.approx(-np.hypot(obs[0] - 0.4, obs[1] - 0.3))  # obs[:2] is the torso's x, y
    assert reward == pytest.approx(-np.hypot(0.9, 0.3), abs=0.02)


def test_a_flip_ends_the_inner_episode_and_the_agent_sees_it():
    env = gym.make("ShiftBench/AntNav-OOS-v0")  # k = 2 inner episodes of 200 steps
    env.reset(seed=0)
    for _ in range(10):
        obs, _, terminated, truncated, info = env.step(np.zeros(8))
        assert obs[-1] == 0.0 and info["inner_episode"] == 0
    place(env, [0.0, 0.0], upside_down=True)
    obs, _, terminated, truncated, info = env.step(np.zeros(8))
    assert obs[-1] == 1.0 and info["inner_episode"] == 1  # the next inner episode starts, flagged
    assert not (terminated or truncated)  # the meta-episode goes on
    assert obs[2] > 0.5  # a fresh start pose: the torso is up again
    place(env, [0.0, 0.0], upside_down=True)
    _, _, terminated, truncated, _ = env.step(np.zeros(8))
    assert terminated and not truncated  # a flip in the last inner episode ends the meta-episode


@pytest.mark.parametrize("env_id", MUJOCO)
@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec_runs_each_mujoco_suite(env_id, mode):
    f = shiftbench.suite(env_id).family
    envs = gym.make_vec(env_id, num_envs=2, vectorization_mode=mode, split="test-4")
    try:
        obs, info = envs.reset(seed=0)
        assert obs.shape == (2, f.meta_obs_dim) and info["task"].shape == (2, 2)
        for _ in range(5):
            obs, reward, *_ = envs.step(np.zeros((2, f.action_dim)))
        assert np.isfinite(obs).all() and reward.shape == (2,)
    finally:
        envs.close()


def green_pixels(frame):
    r, g, b = (frame[..., i].astype(int) for i in range(3))
    return int(((g > 150) & (r < 100) & (b < 100)).sum())


def test_rgb_array_renders_headless_with_the_target_on_the_floor():
    env = gym.make("ShiftBench/AntNav-OOS-v0", meta_episode=False, render_mode="rgb_array")
    env.reset(seed=0, options={"task": [0.6, 0.0]})  # beside the Ant, in the camera's view
    frame = env.render()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8 and frame.std() > 10  # not a blank frame
    assert green_pixels(frame) > 30  # the target disc
    env.reset(seed=0, options={"task": [30.0, 0.0]})  # far out of view: the disc moved with the task
    assert green_pixels(env.render()) == 0
    env.close()


@pytest.mark.parametrize(("kwargs", "message"), [({"reset_noise_scale": -0.1}, "reset_noise_scale must be")])
def test_ant_keywords_are_checked(kwargs, message):
    with pytest.raises(ValueError, match=message):
        gym.make("ShiftBench/AntNav-OOS-v0", **kwargs)


def test_wheeled_frame_is_top_down_with_the_robot_at_the_origin_and_the_target_where_the_task_says():
    env = gym.make("ShiftBench/WheeledNav-OOS-v0", meta_episode=False, render_mode="rgb_array")
    env.reset(seed=0, options={"task": [-0.5, 0.4]})
    frame = env.render()
    assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8

    def pixel(x, y):  # the top camera shows +-0.9 m: x to the right, y up
        return frame[int((0.9 - y) / 1.8 * 256), int((x + 0.9) / 1.8 * 256)].astype(int)

    r, g, b = pixel(-0.5, 0.4)
    assert g > 150 and r < 120 and b < 120  # the target disc
    r, g, b = pixel(0.0, 0.0)
    assert b > r + 40  # the blue chassis
    r, g, b = pixel(0.5, -0.4)
    assert abs(r - g) < 30 and abs(g - b) < 30  # bare (grey) floor
    env.close()


def test_wheeled_robot_drives_forward_spins_and_earns_the_reward_on_the_target():
    env = gym.make("ShiftBench/WheeledNav-OOS-v0", meta_episode=False)
    obs, _ = env.reset(seed=0, options={"task": [0.45, 0.0]})
    assert obs.shape == (12,) and obs[:2] == pytest.approx([0.0, 0.0], abs=1e-6)
    rewards = []
    for _ in range(5):  # full forward: about 0.09 m a step (0.9 m/s)
        obs, reward, *_ = env.step(np.ones(2))
        rewards.append(reward)
    assert 0.3 < obs[0] < 0.5 and abs(obs[1]) < 0.01 and rewards[-1] == 1.0 and rewards[0] == 0.0
    for _ in range(5):  # left wheel back, right forward: it spins left in place
        obs, *_ = env.step(np.array([-1.0, 1.0]))
    assert obs[9] > 3.0  # yaw rate, rad/s


def test_block_push_pays_when_the_block_is_on_the_target_scaled_to_the_table():
    from shiftbench.envs.block_push import BLOCK_START, SCALE

    env = gym.make("ShiftBench/BlockPush-OOS-v0", meta_episode=False, render_mode="rgb_array")
    obs, info = env.reset(seed=0, options={"task": [1.0, 0.0]})
    unwrapped = env.unwrapped
    assert obs.shape == (10,) and obs[6:8] == pytest.approx(BLOCK_START, abs=1e-4) and not info["is_success"]
    assert unwrapped.target() == pytest.approx(BLOCK_START + np.array([SCALE, 0.0]))
    assert 1.05 + 0.1 <= unwrapped.target()[0] <= 1.55 - 0.1  # the farthest test target is well on the table
    assert env.render().std() > 10
    utils, model, data = unwrapped._utils, unwrapped.fetch.model, unwrapped.fetch.data
    qpos = utils.get_joint_qpos(model, data, "object0:joint").copy()
    qpos[:2] = unwrapped.target() + np.array([0.03, 0.0])  # 3 cm off: within the 5 cm radius
    utils.set_joint_qpos(model, data, "object0:joint", qpos)
    _, reward, terminated, truncated, info = env.step(np.zeros(4))
    assert reward == 1.0 and info["is_success"] and not (terminated or truncated)
    env.close()


def test_object_loc_pays_on_touch_and_each_inner_episode_puts_the_cube_back():
    env = gym.make("ShiftBench/ObjectLoc-OOS-v0", render_mode="rgb_array")  # the meta-episode: k = 2 of H = 50
    obs, info = env.reset(seed=0, options={"task": [0.15, 0.0]})
    unwrapped = env.unwrapped
    place = unwrapped.fetch.initial_gripper_xpos[:2] + np.array([0.15, 0.0])
    assert obs.shape == (25,) and not info["success"] and env.render().std() > 10
    assert unwrapped.cube()[:2] == pytest.approx(place, abs=1e-6)
    rewards = []
    for _ in range(8):  # straight at it, 6-d action: translation, no rotation
        obs, reward, *_ = env.step(np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
        rewards.append(reward)
    assert rewards[0] == 0.0 and rewards[-1] == 1.0 and obs[-2] == 1.0  # touched; prev_reward shows it
    for _ in range(2):  # a turn about the world z axis shows in the observation (the weld lags the command)
        obs, *_ = env.step(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0]))
    assert 0.01 < obs[12] <= 0.1 and np.abs(obs[10:12]).max() < 0.3 * obs[12]  # rad over the last step
    for _ in range(40):  # to the end of the first inner episode
        obs, _, terminated, truncated, info = env.step(np.zeros(6))
    assert obs[-1] == 1.0 and info["inner_episode"] == 1 and not (terminated or truncated)
    assert unwrapped.cube()[:2] == pytest.approx(place, abs=1e-6)  # back where the task puts it
    env.close()


@pytest.mark.parametrize(
    "env_id",
    [f"ShiftBench/{f}-OOS-v0" for f in ("WheeledNav", "AntNav", "BlockPush", "ObjectLoc")]
    + ["ShiftBench/ObjectLoc-OOS-v1"],
)
def test_frames_have_the_width_and_height_asked_for_and_bad_sizes_are_refused(env_id):
    env = gym.make(env_id, render_mode="rgb_array", width=96, height=64)
    env.reset(seed=0)
    frame = env.render()
    env.close()
    assert frame.shape == (64, 96, 3) and frame.dtype == np.uint8 and frame.std() > 0
    for size, message in [({"width": 0}, "width must be an integer >= 1"), ({"height": 5000}, "height must be")]:
        with pytest.raises(ValueError, match=message):
            gym.make(env_id, **size)


def test_the_batched_envs_thread_count_follows_the_machine_and_never_changes_the_numbers(monkeypatch):
    from shiftbench.envs.mujoco_physics import default_threads

    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert default_threads() == 1  # as Ray sets it for a one-CPU task
    monkeypatch.delenv("OMP_NUM_THREADS")
    assert default_threads() == len(os.sched_getaffinity(0))
    outputs = []
    for threads in (1, 3):
        envs = gym.make_vec(
            "ShiftBench/AntNav-OOS-v0", num_envs=4, vectorization_mode="vector_entry_point", num_threads=threads
        )
        assert envs.unwrapped.physics.num_threads == threads
        obs, _ = envs.reset(seed=1)
        for action in np.random.default_rng(0).uniform(-1, 1, (30, 4, 8)):
            obs, reward, *_ = envs.step(action)
        outputs.append((obs, reward))
        envs.close()
    np.testing.assert_array_equal(outputs[0][0], outputs[1][0])
    np.testing.assert_array_equal(outputs[0][1], outputs[1][1])


@pytest.mark.parametrize("value", [0, 1025, 2.0, True, "2"])
def test_a_bad_thread_count_is_refused_by_name(value):
    with pytest.raises(ValueError, match="num_threads must be an integer >= 1"):
        gym.make_vec(
            "ShiftBench/WheeledNav-OOS-v0", num_envs=2, vectorization_mode="vector_entry_point", num_threads=value
        )
    with pytest.raises(ValueError, match="unknown keyword 'num_threads'"):  # the plain env steps on its own thread
        gym.make("ShiftBench/WheeledNav-OOS-v0", num_threads=2)


def test_set_state_puts_the_body_where_asked_and_refuses_a_bad_shape():
    env = gym.make("ShiftBench/WheeledNav-OOS-v0", meta_episode=False)
    env.reset(seed=0)
    unwrapped = env.unwrapped
    qpos = unwrapped.model.qpos0.copy()
    qpos[:2] = [0.3, -0.2]
    unwrapped.set_state(qpos, np.zeros(unwrapped.model.nv))
    obs, *_ = env.step(np.zeros(2))
    assert obs[:2] == pytest.approx([0.3, -0.2], abs=1e-3)
    with pytest.raises(ValueError, match=r"qpos must be a finite array of shape \(9,\)"):
        unwrapped.set_state(np.zeros(3), np.zeros(unwrapped.model.nv))
    with pytest.raises(ValueError, match="qvel must be a finite array"):
        unwrapped.set_state(qpos, np.full(unwrapped.model.nv, np.nan))


@pytest.mark.parametrize(
    ("family", "tasks", "touches"),
    [("ObjectLoc", ([0.06, 0.02], [-0.03, -0.07], [0.0, 0.09]), 30), ("BlockPush", ([0.4, 0.2], [0.1, 0.45]), 20)],
)
def test_the_fetch_v1_envs_play_v0s_task_on_the_batched_physics(family, tasks, touches):
    """v1 against v0 on the same tasks and actions (the oracle's, then random ones), v0's solver started cold at
    every env step as v1's is: the same rewards, the same observations to 1e-6."""
    v0 = gym.make(f"ShiftBench/{family}-OOS-v0", meta_episode=False).unwrapped
    v1 = gym.make(f"ShiftBench/{family}-OOS-v1", meta_episode=False).unwrapped
    rng = np.random.default_rng(0)
    rewarded = 0
    for task in tasks:
        obs0, _ = v0.reset(options={"task": task})
        obs1, info1 = v1.reset(options={"task": task})
        np.testing.assert_allclose(obs1, obs0, atol=1e-12)  # ObjectLoc's quaternions: composed or from the matrix
        assert not info1["is_success"]  # a reset takes no step
        assert v1.physics.initial_grip == pytest.approx(v0.fetch.initial_gripper_xpos, abs=0)
        for t in range(60):
            action = rng.uniform(-1, 1, v1.action_space.shape).astype(np.float32)
            if t < 45:  # the oracle's approach and push: contact-rich
                action = v1.oracle_action()
                np.testing.assert_allclose(action, v0.oracle_action(), atol=1e-4)
            v0.data.qacc_warmstart[:] = 0.0
            obs0, reward0, *_ = v0.step(action)
            obs1, reward1, *_ = v1.step(action)
            assert reward1 == reward0
            np.testing.assert_allclose(obs1, obs0, atol=1e-6)
            rewarded += reward1
    assert rewarded > touches  # the oracle touched the cubes (pushed the blocks home): the sensors were read
    v0.close()
    v1.close()


@pytest.mark.parametrize("family", ["WheeledNav", "ObjectLoc", "BlockPush"])
def test_a_target_in_the_reward_space_maps_back_to_its_task(family):
    """``goal_tasks`` inverts where each physics puts a task's target in the space its reward reads: the chassis'
    x, y (the task itself), the cube's place beside the gripper's start (any height), the block's scaled target."""
    tasks = np.array([[0.06, 0.02], [-0.03, -0.07], [0.4, 0.2]])
    envs = gym.make_vec(shiftbench.suite(f"{family}-OOS").env_id, num_envs=1, vectorization_mode="vector_entry_point")
    physics = envs.physics
    envs.close()
    if family == "ObjectLoc":
        goals = np.concatenate([physics.object_start(tasks), np.full((3, 1), 0.42)], axis=1)
    elif family == "BlockPush":
        goals = physics.target(tasks)
    else:
        goals = tasks
    np.testing.assert_allclose(physics.goal_tasks(goals), tasks, atol=1e-12)
    assert np.allclose(physics.imagined_tasks(tasks[::-1], goals), tasks) == (family != "ObjectLoc")


def test_the_batched_fetch_quaternion_helpers_are_mujocos():
    import mujoco

    from shiftbench.envs.fetch import quat_mul, quat_to_rotation, rotation_to_quat

    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((2, 20, 4))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    angles = rng.uniform(-1.5, 1.5, (20, 3))
    angles[0] = 0.0  # no turn: the identity
    for i in range(20):
        product, velocity, turn = np.empty(4), np.empty(3), np.empty(4)
        mujoco.mju_mulQuat(product, a[i], b[i])
        mujoco.mju_quat2Vel(velocity, a[i], 1.0)
        theta = np.linalg.norm(angles[i])
        mujoco.mju_axisAngle2Quat(turn, angles[i] / theta if theta else np.array([1.0, 0, 0]), theta)
        np.testing.assert_allclose(quat_mul(a[i : i + 1], b[i : i + 1])[0], product, atol=1e-15)
        np.testing.assert_allclose(quat_to_rotation(a[i : i + 1])[0], velocity, atol=1e-12)
        np.testing.assert_allclose(rotation_to_quat(angles[i : i + 1])[0], turn, atol=1e-15)
    np.testing.assert_allclose(quat_to_rotation(rotation_to_quat(angles)), angles, atol=1e-12)
