"""The Gymnasium environments: API checks, determinism, episode rules, difficulty guards."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import quaddqn  # noqa: F401  (registers the ids)
from quaddqn.env import ACTION_SETS, NavConfig, NavVectorEnv, QuadNavEnv, decode_depth
from quaddqn.errors import QuaddqnError
from quaddqn.evaluate import run_episodes, summarise
from quaddqn.policies import make_policy
from quaddqn.registration import ENV_IDS
from quaddqn.tasks import TERMS

#: Warnings check_env may raise, each with why it is fine here: none so far.
ALLOWED_WARNINGS: dict[str, str] = {}


def _rollout(env, seed: int, steps: int, actions: np.ndarray):
    obs, _ = env.reset(seed=seed)
    frames, rewards, infos = [obs["depth"].copy()], [], []
    for t in range(steps):
        obs, reward, terminated, truncated, info = env.step(int(actions[t]))
        frames.append(obs["depth"].copy())
        rewards.append(reward)
        infos.append(info)
        if terminated or truncated:
            break
    return np.array(frames), np.array(rewards), infos


@pytest.mark.parametrize("env_id", sorted(ENV_IDS))
def test_check_env_passes_on_every_registered_id(env_id):
    env = gym.make(env_id).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    unexpected = [
        str(w.message) for w in caught if not any(a in str(w.message) for a in ALLOWED_WARNINGS)
    ]
    assert not unexpected, unexpected


def test_stable_baselines3_check_env():
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sb3_check_env(QuadNavEnv(zone="A"), warn=True)


def test_same_seed_same_rollout_bit_for_bit():
    actions = np.random.default_rng(0).integers(0, 5, 60)
    a = _rollout(QuadNavEnv(zone="D"), 123, 60, actions)
    b = _rollout(QuadNavEnv(zone="D"), 123, 60, actions)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    c = _rollout(QuadNavEnv(zone="D"), 124, 60, actions)
    assert len(c[1]) != len(a[1]) or not np.array_equal(c[1], a[1])


def test_vector_drone_zero_flies_like_the_single_env():
    actions = np.random.default_rng(1).integers(0, 5, 40)
    frames, rewards, _ = _rollout(QuadNavEnv(zone="A"), 7, 40, actions)
    venv = NavVectorEnv(3, NavConfig(zone="A"))
    obs, _ = venv.reset(seed=7)
    np.testing.assert_array_equal(obs["depth"][0], frames[0])
    for t in range(len(rewards)):
        obs, reward, terminated, truncated, info = venv.step(np.array([actions[t], 2, 4]))
        assert reward[0] == rewards[t]
        if terminated[0] or truncated[0]:
            np.testing.assert_array_equal(info["final_obs"]["depth"][0], frames[t + 1])
            break
        np.testing.assert_array_equal(obs["depth"][0], frames[t + 1])


def test_collision_terminates_and_autoreset_keeps_the_final_observation():
    venv = NavVectorEnv(2, NavConfig(zone="B"))
    venv.reset(seed=0)
    straight = int(np.argmin(np.abs(ACTION_SETS["yaw5"].values_deg)))
    seen = set()
    for _ in range(200):
        obs, reward, terminated, truncated, info = venv.step(np.full(2, straight))
        for i in np.flatnonzero(terminated):
            if i in seen:
                continue
            seen.add(i)
            assert info["end_reason"][i] == "collision"
            assert info["collision"][i] and not info["is_success"][i]
            assert info["_final_obs"][i] and info["episode"]["l"][i] > 0
            assert info["contact_depth_m"][i] >= 0 and reward[i] < -10
            # The final frame shows the wall close; the returned one is the next episode's first.
            near = decode_depth(info["final_obs"]["depth"][i, -1], "uint8", 20.0)
            first = decode_depth(obs["depth"][i, -1], "uint8", 20.0)
            assert np.median(near) < np.median(first)
        if len(seen) == 2:
            break
    assert seen == {0, 1}, "flying straight in zone B must hit the first wall"


def test_info_carries_the_documented_keys_and_reward_terms_sum_to_the_reward():
    env = QuadNavEnv(zone="D")
    env.reset(seed=3)
    _, reward, _, _, info = env.step(1)
    for key in (
        "is_success",
        "collision",
        "end_reason",
        "checkpoints_reached",
        "path_length_m",
        "min_clearance_m",
        "roll_deg",
        "pitch_deg",
        "yaw_deg",
    ):
        assert key in info
    w = env.config.rewards.as_dict()
    total = sum(w[t] * info[f"reward_{t}"] for t in TERMS)
    assert total == pytest.approx(reward)
    assert 0 < info["path_length_m"] < 1.0  # 0.2 s at up to 2 m/s


def test_truncation_at_the_step_limit_and_the_curriculum():
    env = QuadNavEnv(zone="C", max_steps=5, curriculum_base=3, curriculum_slope=1.0)
    for episode, limit in enumerate([3, 4, 5, 5]):
        env.reset(seed=episode)
        for t in range(limit):
            _, _, terminated, truncated, info = env.step(2)
            assert not terminated
            assert truncated == (t == limit - 1), (episode, t)
        assert info["end_reason"] == "time_limit"


def test_avoid_only_zone_has_no_goal_and_rewards_survival():
    env = QuadNavEnv(arena="blocks", zone="avoid")
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs["goal"], 0.0)
    _, reward, _, _, info = env.step(2)
    assert info["reward_alive"] == 1.0 and info["reward_progress"] == 0.0
    assert reward > 0


def test_zone_all_draws_zones_per_episode():
    env = QuadNavEnv(zone="all")
    zones = {env.reset(seed=s)[1]["zone"] for s in range(12)}
    assert zones == {"A", "B", "C", "D"}


def test_a_zone_named_twice_is_drawn_twice_as_often():
    env = QuadNavEnv(zone="A,C,C")
    zones = [env.reset(seed=s)[1]["zone"] for s in range(300)]
    share = zones.count("C") / len(zones)  # 2/3; binomial sd 0.027 over 300 episodes
    assert set(zones) == {"A", "C"} and abs(share - 2 / 3) < 0.1


def test_encodings_decode_back_to_metres():
    depth = {}
    for encoding in ("uint8", "uint8_inverse", "metres", "inverse"):
        env = QuadNavEnv(zone="D", encoding=encoding)
        obs, _ = env.reset(seed=5)
        assert env.observation_space.contains(obs)
        depth[encoding] = decode_depth(obs["depth"], encoding, 20.0)
    np.testing.assert_allclose(depth["uint8"], depth["metres"], atol=20.0 / 255)
    far = depth["metres"] > 1.0
    np.testing.assert_allclose(depth["inverse"][far], depth["metres"][far], rtol=1e-5)


def test_bad_config_names_the_key():
    with pytest.raises(QuaddqnError, match="env config: frame_stack: must be >= 1"):
        QuadNavEnv(frame_stack=0)
    with pytest.raises(QuaddqnError, match="env config: colour: unknown key"):
        QuadNavEnv(colour="red")
    with pytest.raises(QuaddqnError, match="unknown zone 'Q'"):
        QuadNavEnv(zone="Q")


def test_frame_stack_repeats_the_first_frame_and_shifts():
    env = QuadNavEnv(zone="A", frame_stack=3)
    obs, _ = env.reset(seed=0)
    assert obs["depth"].shape == (3, 84, 84)
    np.testing.assert_array_equal(obs["depth"][0], obs["depth"][2])
    newer, *_ = env.step(2)
    np.testing.assert_array_equal(newer["depth"][1], obs["depth"][2])


def test_render_modes():
    env = QuadNavEnv(zone="D", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(2)
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 10
    env.close()
    depth_env = QuadNavEnv(zone="D", render_mode="depth_array")
    depth_env.reset(seed=0)
    assert depth_env.render().shape == (84, 84)


def test_simulator_state_round_trip_continues_identically():
    venv = NavVectorEnv(2, NavConfig(zone="D"))
    venv.reset(seed=11)
    rng = np.random.default_rng(0)
    for _ in range(5):
        venv.step(rng.integers(0, 5, 2))
    state = venv.sim.state_dict()
    actions = rng.integers(0, 5, (30, 2))
    first = [venv.step(a)[1] for a in actions]
    other = NavVectorEnv(2, NavConfig(zone="D"))
    other.reset(seed=999)
    other.sim.load_state_dict(state)
    second = [other.step(a)[1] for a in actions]
    np.testing.assert_array_equal(np.array(first), np.array(second))


@pytest.mark.parametrize("zone", ["B", "D"])
def test_difficulty_guards(zone):
    """Flying straight succeeds in under 10% of episodes, the random policy in under 5%."""
    config = NavConfig(zone=zone)
    for name, bar in (("straight", 0.10), ("random", 0.05)):
        rows = run_episodes(
            config, make_policy(name, config, np.random.default_rng(0)), 20, seed=0, num_envs=10
        )
        assert summarise(rows)["success_rate"] < bar, name


@pytest.mark.slow
def test_stable_baselines3_dqn_trains_on_the_env():
    from stable_baselines3 import DQN

    env = QuadNavEnv(zone="A")
    model = DQN(
        "MultiInputPolicy",
        env,
        buffer_size=2000,
        learning_starts=200,
        batch_size=16,
        train_freq=4,
        verbose=0,
        seed=0,
    )
    model.learn(total_timesteps=2000)
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(int(action))


@pytest.mark.parametrize("encoding", ["uint8", "uint8_inverse", "metres", "inverse"])
def test_encoding_kernel_matches_the_numpy_reference_bit_for_bit(encoding):
    from quaddqn import stepping
    from quaddqn.env import encode_reference

    rng = np.random.default_rng(0)
    depth = rng.uniform(-1.0, 25.0, (2, 6, 7)).astype(np.float32)
    depth[0, 0, :3] = [0.0, 1.0, 20.0]
    dtype = np.uint8 if encoding.startswith("uint8") else np.float32
    frames = np.zeros((2, 3, 6, 7), dtype=dtype)
    stepping.encode_frames(depth, frames, encoding, 20.0, fill=True)
    expected = encode_reference(depth, encoding, 20.0)
    for k in range(3):
        assert frames[:, k].tobytes() == expected.tobytes()
    newer = depth[::-1].copy()
    stepping.encode_frames(newer, frames, encoding, 20.0, fill=False)
    assert frames[:, 2].tobytes() == encode_reference(newer, encoding, 20.0).tobytes()
    assert frames[:, 1].tobytes() == expected.tobytes()


def test_observation_goal_and_info_match_the_numpy_references():
    from quaddqn.env import euler_angles

    venv = NavVectorEnv(3, NavConfig(zone="D"))
    obs, _ = venv.reset(seed=5)
    sim = venv.sim
    np.testing.assert_array_equal(obs["goal"], sim.goal_vectors(sim.world))
    actions = np.random.default_rng(2).integers(0, 5, (30, 3))
    for t in range(30):
        reward, terminated, truncated, info = sim.step(actions[t])
        np.testing.assert_array_equal(sim.observation()["goal"], sim.goal_vectors(sim.world))
        roll, pitch, yaw = euler_angles(sim.state[:, 6:10])
        for key, angle in (("roll_deg", roll), ("pitch_deg", pitch), ("yaw_deg", yaw)):
            np.testing.assert_array_equal(info[key], np.degrees(angle))
        one = sim.drone_info(1)
        assert list(one) == list(info)
        for key, value in one.items():
            row = info[key][1]
            assert type(value) is type(row.item() if isinstance(row, np.generic) else row), key
            np.testing.assert_array_equal(value, info[key][1])
        for i in np.flatnonzero(terminated | truncated):
            sim.reset_drone(int(i))
            np.testing.assert_array_equal(sim.observation()["goal"], sim.goal_vectors(sim.world))


def test_yaw5_slow_flies_yaw5_at_full_speed_and_halves_the_speed_after():
    """Its first five actions are yaw5's, bit for bit; the last five settle at half the
    forward speed (the flight controller tracks the new setpoint)."""
    actions = np.random.default_rng(3).integers(0, 5, 40)
    fast = _rollout(QuadNavEnv(zone="A"), 11, 40, actions)
    same = _rollout(QuadNavEnv(zone="A", action_set="yaw5_slow"), 11, 40, actions)
    np.testing.assert_array_equal(fast[0], same[0])
    np.testing.assert_array_equal(fast[1], same[1])
    config = NavConfig(zone="A", action_set="yaw5_slow", controller_noise=False)
    venv = NavVectorEnv(2, config)
    venv.reset(seed=0)
    for _ in range(25):  # 5 s: straight ahead, at full speed and at half of it
        venv.step(np.array([2, 7]))
    speed = np.linalg.norm(venv.sim.state[:, 3:5], axis=1)
    np.testing.assert_allclose(speed, [2.0, 1.0], atol=0.03)
    assert ACTION_SETS["yaw5_slow"].labels()[7] == "+0 deg/s at 0.5x speed"


@pytest.mark.parametrize("policy", ["straight", "reactive", "planner"])
def test_the_baselines_fly_yaw5_slow_at_full_speed_as_they_fly_yaw5(policy):
    rows = {}
    for action_set in ("yaw5", "yaw5_slow"):
        config = NavConfig(arena="fields", zone="pillars", action_set=action_set)
        act = make_policy(policy, config, np.random.default_rng(0))
        rows[action_set] = run_episodes(config, act, 2, seed=4, num_envs=2)
    assert [r["return"] for r in rows["yaw5"]] == [r["return"] for r in rows["yaw5_slow"]]


def test_an_action_set_hands_its_q_values_on_by_command():
    sets = ACTION_SETS
    assert sets["yaw5_slow"].init_map(sets["yaw5"]) == [0, 1, 2, 3, 4] * 2
    assert sets["yaw5"].init_map(sets["yaw5_slow"]) == [0, 1, 2, 3, 4]  # the full-speed ones
    assert sets["yaw5"].init_map(sets["paper_yaw5"]) is None  # other rates
    assert sets["roll3"].init_map(sets["yaw5"]) is None  # another mode
    assert sets["yaw5_slow"].full_speed.tolist() == [0, 1, 2, 3, 4]
    assert sets["yaw5"].speed_scales.tolist() == [1.0] * 5
