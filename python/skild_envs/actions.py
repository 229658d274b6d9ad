"""Checks of the actions a caller hands in: integer dtype and the expected shape, named in a
``ValueError`` (the range is checked in Rust, which names the env and the value)."""

import numpy as np


def as_actions(env_id, actions, shape):
    """``actions`` as a contiguous int64 array of ``shape``."""
    a = np.asarray(actions)
    if a.dtype.kind not in "iu":
        raise ValueError(
            f"{env_id}: actions must be integers (int64), shape {shape}; got dtype {a.dtype}"
        )
    if a.shape != shape:
        raise ValueError(f"{env_id}: actions must have shape {shape}; got shape {a.shape}")
    return np.ascontiguousarray(a, dtype=np.int64)
