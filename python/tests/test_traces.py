"""Every public reference trace replayed through the Python API, all episodes of a file as one
batch of ``make_vec``: every observation (flat, and per factor through the factor layout),
every task's reward and success, the truncation flags and every ground-truth graph."""

import json

import numpy as np
import pytest

import skild_envs

TRACES = ["installing_printer", "thawing", "cleaning_car", "minecraft2d"]


def read_episodes(path):
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def decode_factor(flat_block, nvec):
    """The variable values of one factor's one-hot block."""
    values, offset = [], 0
    for n in nvec:
        values.append(int(np.argmax(flat_block[offset : offset + n])))
        offset += n
    return values


def check_obs(env, obs, expected_flat, expected_dict, where):
    np.testing.assert_array_equal(obs, np.asarray(expected_flat, np.float32), err_msg=where)
    for k, ep_obs in enumerate(expected_dict):
        for name, nvec in zip(env.layout.factor_names, env.layout.factor_nvecs):
            block = obs[k, env.factor_layout[name]]
            assert decode_factor(block, nvec) == ep_obs[name], f"{where}: env {k} obs[{name}]"


@pytest.mark.parametrize("env_id", TRACES)
def test_trace_replays_exactly(shared_dir, env_id):
    episodes = read_episodes(shared_dir / "traces" / f"{env_id}.jsonl")
    assert len(episodes) == 20
    env = skild_envs.make_vec(env_id, len(episodes), seed=0)
    assert env.layout.tasks == tuple(episodes[0]["tasks"])
    assert env.layout.flat_dim == episodes[0]["flat_dim"]
    obs, info = env.reset(options={"states": [ep["initial_state"] for ep in episodes]})
    check_obs(
        env,
        obs,
        [ep["initial_flat_obs"] for ep in episodes],
        [ep["initial_obs"] for ep in episodes],
        f"{env_id} initial",
    )
    horizon = len(episodes[0]["steps"])
    assert horizon == env.layout.horizon
    assert all(len(ep["steps"]) == horizon for ep in episodes)
    tasks = env.layout.tasks
    for t in range(horizon):
        steps = [ep["steps"][t] for ep in episodes]
        for k, step in enumerate(steps):
            if step["rng"]:
                env.force_draws(k, [d["result"] for d in step["rng"]])
        actions = np.array([s["action"] for s in steps], dtype=np.int64)
        obs, reward, terminated, truncated, info = env.step(actions)
        where = f"{env_id} step {t}"
        check_obs(env, obs, [s["flat_obs"] for s in steps], [s["obs"] for s in steps], where)
        expected_rewards = np.array([[s["rewards"][task] for task in tasks] for s in steps])
        np.testing.assert_array_equal(info["task_rewards"], expected_rewards, err_msg=where)
        np.testing.assert_array_equal(reward, expected_rewards[:, 0], err_msg=where)
        expected_success = np.array([[s["success"][task] for task in tasks] for s in steps])
        np.testing.assert_array_equal(info["task_success"], expected_success, err_msg=where)
        np.testing.assert_array_equal(terminated, [s["terminated"] for s in steps], err_msg=where)
        np.testing.assert_array_equal(truncated, [s["truncated"] for s in steps], err_msg=where)
        expected_graph = np.array([s["factor_graph"] for s in steps], dtype=bool)
        np.testing.assert_array_equal(info["graph"], expected_graph, err_msg=where)
    assert truncated.all(), f"{env_id}: every episode ends by truncation at the horizon"


@pytest.mark.parametrize("env_id", TRACES)
def test_single_env_replays_the_first_episode(shared_dir, env_id):
    with open(shared_dir / "traces" / f"{env_id}.jsonl") as f:
        episode = json.loads(f.readline())
    env = skild_envs.SkildEnv(env_id)
    obs, _ = env.reset(options={"state": episode["initial_state"]})
    np.testing.assert_array_equal(obs, np.asarray(episode["initial_flat_obs"], np.float32))
    for step in episode["steps"]:
        if step["rng"]:
            env.force_draws([d["result"] for d in step["rng"]])
        obs, reward, terminated, truncated, info = env.step(step["action"])
        where = f"{env_id} step {step['t']}"
        np.testing.assert_array_equal(obs, np.asarray(step["flat_obs"], np.float32), where)
        assert reward == step["rewards"][env.task], where
        assert truncated == step["truncated"] and terminated == step["terminated"], where
        np.testing.assert_array_equal(info["graph"], np.asarray(step["factor_graph"], bool), where)
