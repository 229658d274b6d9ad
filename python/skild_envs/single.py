"""``SkildEnv``: one env as a ``gymnasium.Env`` (what ``gymnasium.make("skild/...-v0")``
returns): a batch of one in Rust, with the same info as the vector env, per env."""

import json

import gymnasium
import numpy as np

from . import _native
from .actions import as_actions
from .layout import env_layout, resolve_env_id

_SEED_RANGE = 2**63


class SkildEnv(gymnasium.Env):
    """One env of ``env_id``; observations are the flat one-hot vector (float32), the reward is
    task ``task``'s. ``info`` holds ``graph`` ``(N, N+1)``, ``task_rewards`` and
    ``task_success`` ``(T,)``, ``tasks`` and ``factor_layout``. Episodes end by truncation at
    the env's horizon."""

    metadata = {"render_modes": []}

    def __init__(self, env_id, task=None, render_mode=None):
        env_id = resolve_env_id(env_id)
        if render_mode is not None:
            raise ValueError(f"{env_id}: render_mode must be None; got {render_mode!r}")
        self._native = _native.NativeVecEnv(env_id, 1, 0, task, True)
        self.layout = env_layout(env_id)
        self.env_id = env_id
        self.task = task if task is not None else self.layout.tasks[0]
        self.observation_space = self.layout.observation_space()
        self.action_space = self.layout.action_space()

    @property
    def factor_layout(self):
        """Factor name -> slice of the flat observation."""
        return self.layout.as_info()

    def reset(self, *, seed=None, options=None):
        """Start an episode; ``options={"state": ...}`` restores a state in the trace
        ``initial_state`` form instead of the seeded start."""
        super().reset(seed=seed)
        obs = self._native.reset(int(self.np_random.integers(_SEED_RANGE)))
        state = (options or {}).get("state")
        if state is not None:
            self._native.set_state(0, json.dumps(state))
            obs = self._native.observation()
        n, t = self.layout.num_factors, len(self.layout.tasks)
        info = self._info(
            np.eye(n, n + 1, dtype=bool), np.zeros(t, np.float32), np.zeros(t, bool)
        )
        return obs[0], info

    def step(self, action):
        a = np.asarray(action)
        if a.shape == ():
            a = a.reshape(1)
        actions = as_actions(self.env_id, a, (1,))
        obs, reward, terminated, truncated, task_rewards, task_success, graph, _ = (
            self._native.step(actions)
        )
        info = self._info(graph[0], task_rewards[0], task_success[0])
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), info

    def force_draws(self, results):
        """Results to use, in order, for the random draws of the next step (trace replay)."""
        self._native.force_draws(0, [int(r) for r in results])

    def _info(self, graph, task_rewards, task_success):
        return {
            "graph": graph,
            "task_rewards": task_rewards,
            "task_success": task_success,
            "tasks": self.layout.tasks,
            "factor_layout": self.layout.as_info(),
        }
