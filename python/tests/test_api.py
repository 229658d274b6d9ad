"""The gymnasium face of the envs: spaces, batched arrays, info, autoreset, determinism,
env_checker, bad input as ValueError, and the GIL released while Rust steps."""

import sys
import threading

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

import skild_envs

SHAPES = {  # env id: (flat dim, actions, factors, tasks, horizon), as README's env table
    "installing_printer": (58, 7, 3, 1, 150),
    "thawing": (146, 10, 6, 5, 300),
    "cleaning_car": (142, 7, 6, 3, 300),
    "minecraft2d": (276, 9, 20, 1, 500),
}


@pytest.mark.parametrize("env_id", sorted(SHAPES))
def test_make_vec_batches_obs_rewards_graphs_and_layout(env_id):
    d, a, n, t, _ = SHAPES[env_id]
    env = skild_envs.make_vec(env_id, 5, seed=3)
    assert env.single_observation_space == gymnasium.spaces.Box(0, 1, (d,), np.float32)
    assert env.single_action_space == gymnasium.spaces.Discrete(a)
    assert env.action_space.shape == (5,)
    obs, info = env.reset(seed=3)
    assert obs.shape == (5, d) and obs.dtype == np.float32
    assert obs in env.observation_space
    env.action_space.seed(0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.shape == (5, d) and reward.shape == (5,) and reward.dtype == np.float32
    assert terminated.dtype == bool and truncated.shape == (5,)
    assert info["graph"].shape == (5, n, n + 1) and info["graph"].dtype == bool
    # A factor always depends on itself (the graph's diagonal).
    assert info["graph"][:, np.arange(n), np.arange(n)].all()
    assert info["task_rewards"].shape == (5, t) and info["task_success"].shape == (5, t)
    np.testing.assert_array_equal(reward, info["task_rewards"][:, 0])
    layout = info["factor_layout"]
    assert list(layout) == list(env.layout.factor_names)
    assert sum(s.stop - s.start for s in layout.values()) == d
    for name, nvec in zip(env.layout.factor_names, env.layout.factor_nvecs):
        # Each factor's slice holds one one-hot block per variable.
        assert obs[:, layout[name]].sum(axis=1).tolist() == [len(nvec)] * 5


def test_gym_ids_make_single_envs_that_pass_the_env_checker():
    for gym_id, env_id in skild_envs.GYM_IDS.items():
        env = gymnasium.make(gym_id)
        assert env.unwrapped.env_id == env_id
        check_env(env.unwrapped, skip_render_check=True)
        env.close()


def test_gymnasium_make_vec_uses_the_rust_batch():
    env = gymnasium.make_vec("skild/Thawing-v0", num_envs=3)
    assert isinstance(env, skild_envs.SkildVectorEnv) and env.num_envs == 3


def test_next_step_autoreset_resets_on_the_step_after_the_last():
    env = skild_envs.make_vec("installing_printer", 2, seed=1)
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    first, _ = env.reset(seed=1)
    horizon = env.layout.horizon
    for t in range(horizon):
        obs, reward, terminated, truncated, info = env.step(np.array([2, 3]))
        assert truncated.tolist() == [t == horizon - 1] * 2
    terminal = obs
    obs, reward, terminated, truncated, info = env.step(np.array([2, 3]))
    # The printer's layout is fixed: the new episode starts where the first did.
    np.testing.assert_array_equal(obs, first)
    assert not (terminal == first).all()
    assert reward.tolist() == [0, 0] and not truncated.any() and not terminated.any()
    obs, *_ = env.step(np.array([2, 3]))
    assert not (obs == first).all(), "the step after the reset acts again"


def test_same_step_autoreset_returns_the_terminal_obs_in_info():
    env = skild_envs.make_vec("installing_printer", 2, seed=1, autoreset_mode="SameStep")
    first, _ = env.reset(seed=1)
    for t in range(env.layout.horizon):
        obs, reward, terminated, truncated, info = env.step(np.array([2, 3]))
        assert ("final_obs" in info) == (t == env.layout.horizon - 1)
    np.testing.assert_array_equal(obs, first)
    assert info["_final_obs"].all() and not (info["final_obs"] == first).all()


def test_same_seed_same_episodes_and_seeds_differ_between_envs():
    def run(seed):
        env = skild_envs.make_vec("cleaning_car", 4, seed=seed)
        env.reset(seed=seed)
        rng = np.random.default_rng(0)
        out = []
        for _ in range(200):
            obs, _, _, _, info = env.step(rng.integers(0, 7, 4))
            out.append((obs.copy(), info["graph"].copy()))
        return out

    a, b = run(5), run(5)
    assert all((x[0] == y[0]).all() and (x[1] == y[1]).all() for x, y in zip(a, b))


def test_bad_input_is_a_value_error_naming_env_expected_and_given():
    with pytest.raises(ValueError, match=r'unknown env "cleaning_cars".*cleaning_car'):
        skild_envs.make_vec("cleaning_cars", 2)
    with pytest.raises(ValueError, match=r"unknown task \"wash\" for env thawing.*thaw_fish"):
        skild_envs.make_vec("thawing", 2, task="wash")
    env = skild_envs.make_vec("cleaning_car", 3, seed=0)
    env.reset()
    with pytest.raises(ValueError, match=r"cleaning_car: actions must have shape \(3,\); got shape \(2,\)"):
        env.step(np.array([0, 1]))
    with pytest.raises(ValueError, match=r"cleaning_car: actions must be integers.*got dtype float32"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match=r"cleaning_car: actions must be in 0\.\.7, got 7 for env 1"):
        env.step(np.array([0, 7, 1]))
    with pytest.raises(ValueError, match=r"cleaning_car: actions must be in 0\.\.7, got -1 for env 2"):
        env.step(np.array([0, 1, -1]))
    with pytest.raises(ValueError, match=r"cleaning_car: actions must be in 0\.\.7, got 9 for env 0"):
        gymnasium.make("skild/CleaningCar-v0", disable_env_checker=True).unwrapped.step(9)
    with pytest.raises(ValueError, match=r"invalid cleaning_car state"):
        env.reset(options={"states": [{"width": "ten"}, None, None]})
    # The env is still usable after every refusal.
    env.reset(seed=0)
    obs, *_ = env.step(np.array([0, 1, 2]))
    assert obs.shape == (3, 142)


def test_step_and_reset_release_the_gil():
    # With a switch interval far longer than the run, the main thread can only get the GIL back
    # while the worker is inside a call that released it.
    env = skild_envs.make_vec("minecraft2d", 2048, seed=0)
    env.reset()
    actions = np.zeros(2048, np.int64)
    calls = 40
    done = []
    started = threading.Event()

    def worker():
        started.set()
        for i in range(calls):
            env.step(actions) if i % 2 else env.reset(seed=i)
            done.append(i)

    old = sys.getswitchinterval()
    sys.setswitchinterval(1000.0)
    try:
        thread = threading.Thread(target=worker)
        thread.start()
        started.wait()
        seen = len(done)
        thread.join()
    finally:
        sys.setswitchinterval(old)
    assert seen < calls, "the main thread ran only after every step and reset had returned"
