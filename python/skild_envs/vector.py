"""``SkildVectorEnv``: a ``gymnasium.vector.VectorEnv`` over ``skild_envs::vec_env::AnyVecEnv``.
One Rust call steps the whole batch (GIL released); every array comes back batched, with no
per-env Python loop."""

import json

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _native
from .actions import as_actions
from .layout import env_layout, resolve_env_id

_SEED_RANGE = 2**63


class SkildVectorEnv(VectorEnv):
    """``num_envs`` envs of one type. Observations are the flat one-hot vectors ``(B, D)``
    (float32); ``reward`` is the task ``task``'s (default: the env's first task).

    ``info`` of every step and reset holds ``graph`` ``(B, N, N+1)`` (row = next-state factor,
    last column = the action), ``task_rewards`` and ``task_success`` ``(B, T)`` in the order of
    ``info["tasks"]``, and ``factor_layout`` (factor name -> slice of the flat observation).

    Autoreset is gymnasium's next-step mode by default: the step after an episode's last one
    resets that env (its action is ignored, reward 0). ``AutoresetMode.SAME_STEP`` returns the
    reset observation at once and the terminal one in ``info["final_obs"]`` (``(B, D)``, rows
    of ``info["_final_obs"]``).
    """

    def __init__(
        self, env_id, num_envs, seed=0, task=None, autoreset_mode=AutoresetMode.NEXT_STEP
    ):
        env_id = resolve_env_id(env_id)
        mode = AutoresetMode(autoreset_mode)
        if mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(
                f"{env_id}: autoreset_mode must be next_step or same_step; got {mode.value}"
            )
        self._native = _native.NativeVecEnv(
            env_id, int(num_envs), int(seed), task, mode == AutoresetMode.NEXT_STEP
        )
        self.layout = env_layout(env_id)
        self.env_id = env_id
        self.task = task if task is not None else self.layout.tasks[0]
        self.num_envs = int(num_envs)
        self.metadata = {"autoreset_mode": mode}
        self.single_observation_space = self.layout.observation_space()
        self.single_action_space = self.layout.action_space()
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._all = np.ones(self.num_envs, dtype=bool)
        # The first unseeded reset starts from `seed`, later ones from seeds drawn from it.
        self._np_random, self._np_random_seed = seeding.np_random(int(seed))
        self._next_seed = int(seed)

    @property
    def factor_layout(self):
        """Factor name -> slice of the flat observation."""
        return self.layout.as_info()

    def reset(self, *, seed=None, options=None):
        """Restart every env. ``options={"states": [...]}`` then restores env k to the k-th
        state (trace ``initial_state`` form; ``None`` keeps the seeded start)."""
        super().reset(seed=seed)
        if seed is None:
            seed = self._next_seed
        self._next_seed = int(self.np_random.integers(_SEED_RANGE))
        obs = self._native.reset(int(seed))
        states = (options or {}).get("states")
        if states is not None:
            if len(states) != self.num_envs:
                raise ValueError(
                    f"{self.env_id}: options['states'] must hold {self.num_envs} states, "
                    f"got {len(states)}"
                )
            for k, state in enumerate(states):
                if state is not None:
                    self._native.set_state(k, json.dumps(state))
            obs = self._native.observation()
        n = self.layout.num_factors
        graph = np.broadcast_to(np.eye(n, n + 1, dtype=bool), (self.num_envs, n, n + 1)).copy()
        t = len(self.layout.tasks)
        info = self._info(
            graph,
            np.zeros((self.num_envs, t), np.float32),
            np.zeros((self.num_envs, t), bool),
        )
        return obs, info

    def step(self, actions):
        actions = as_actions(self.env_id, actions, (self.num_envs,))
        obs, reward, terminated, truncated, task_rewards, task_success, graph, final_obs = (
            self._native.step(actions)
        )
        info = self._info(graph, task_rewards, task_success)
        if final_obs is not None:
            done = terminated | truncated
            info["final_obs"] = final_obs
            info["_final_obs"] = done
        return obs, reward, terminated, truncated, info

    def force_draws(self, k, results):
        """Results to use, in order, for the random draws of env k's next step (the drop layer of
        thawing and cleaning_car; trace replay)."""
        self._native.force_draws(int(k), [int(r) for r in results])

    def _info(self, graph, task_rewards, task_success):
        return {
            "graph": graph,
            "_graph": self._all,
            "task_rewards": task_rewards,
            "_task_rewards": self._all,
            "task_success": task_success,
            "_task_success": self._all,
            "tasks": self.layout.tasks,
            "factor_layout": self.layout.as_info(),
        }


def make_vec(env_id, num_envs, seed=0, task=None, autoreset_mode=AutoresetMode.NEXT_STEP):
    """``num_envs`` envs of ``env_id`` (a skild id such as ``cleaning_car`` or a gymnasium id
    such as ``skild/CleaningCar-v0``) as a ``gymnasium.vector.VectorEnv``."""
    return SkildVectorEnv(env_id, num_envs, seed=seed, task=task, autoreset_mode=autoreset_mode)
