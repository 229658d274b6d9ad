"""The static description of an env: factors and their slices of the flat observation,
actions, tasks, horizon (read from the Rust spec, never restated here)."""

import json
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from gymnasium import spaces

from . import _native


@dataclass(frozen=True)
class EnvLayout:
    """Factor names, their variables' cardinalities and slices of the flat one-hot observation."""

    env_id: str
    factor_names: tuple
    factor_nvecs: tuple
    factor_slices: dict
    action_names: tuple
    tasks: tuple
    horizon: int
    flat_dim: int

    @property
    def num_factors(self):
        return len(self.factor_names)

    @property
    def num_actions(self):
        return len(self.action_names)

    def observation_space(self):
        """The flat one-hot observation of one env."""
        return spaces.Box(0.0, 1.0, shape=(self.flat_dim,), dtype=np.float32)

    def action_space(self):
        """The primitive actions of one env."""
        return spaces.Discrete(self.num_actions)

    def as_info(self):
        """What ``info["factor_layout"]`` holds: factor name -> slice of the flat observation."""
        return dict(self.factor_slices)


def resolve_env_id(env_id):
    """A skild env id from a skild id or a ``skild/...-v0`` gymnasium id."""
    from . import GYM_IDS

    return GYM_IDS.get(env_id, env_id)


@lru_cache(maxsize=None)
def env_layout(env_id):
    """The layout of ``env_id``; an unknown id is a ``ValueError`` listing the known ones."""
    spec = json.loads(_native.spec_json(resolve_env_id(env_id)))
    factors = spec["factors"]
    return EnvLayout(
        env_id=spec["id"],
        factor_names=tuple(f["name"] for f in factors),
        factor_nvecs=tuple(tuple(f["nvec"]) for f in factors),
        factor_slices={f["name"]: slice(f["flat_start"], f["flat_stop"]) for f in factors},
        action_names=tuple(spec["action_names"]),
        tasks=tuple(spec["tasks"]),
        horizon=spec["horizon"],
        flat_dim=spec["flat_dim"],
    )
