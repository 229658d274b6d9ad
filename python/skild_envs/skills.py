"""Released skill sets from Python: the frozen skill networks act in Rust, with the actor's
own code, so a high-level policy written in PyTorch (or anything else) can pick SkiLD's
skills and leave the primitive actions to them."""

import os

import numpy as np

from . import _native

SKILL_COLUMNS = ("factor", "parents", "z", "counter")


class Skills:
    """The skill policies of one released set (``models/NAME``).

    A skill row is ``(factor, parents, z, counter)``: the target factor and desired parent bits
    of a history row (``history()``), the diversity index ``z`` in ``0..num_z`` and the reached
    counter of the execution so far (0 until the desired row has been induced, then 1).
    """

    def __init__(self, path):
        self.path = os.fspath(path)
        self._native = _native.NativeSkills(self.path)
        self.env_id = self._native.env_id
        self.method = self._native.method
        self.num_z = self._native.num_z
        self.num_factor_nets = self._native.num_factor_nets

    def history(self):
        """The graph history ``(H, 2)`` int64: (factor, parents) of each row."""
        return self._native.history()

    def history_text(self):
        """The history rows as text, e.g. ``agent, rag, action -> rag``."""
        return self._native.history_text()

    def act(self, obs, skill):
        """Greedy primitive actions ``(B,)`` int64 for flat observations ``obs`` ``(B, D)`` (what
        ``make_vec`` returns) and skill rows ``skill`` ``(B, 4)``."""
        obs = np.ascontiguousarray(obs, dtype=np.float32)
        skill = np.asarray(skill)
        if skill.dtype.kind not in "iu":
            raise ValueError(
                f"skills for {self.env_id}: skill must be integers (factor, parents, z, counter); "
                f"got dtype {skill.dtype}"
            )
        if obs.ndim == 1:
            obs, skill = obs[None], skill.reshape(1, -1)
        if obs.ndim != 2 or skill.ndim != 2:
            raise ValueError(
                f"skills for {self.env_id}: obs must be (B, D) and skill (B, 4); "
                f"got shapes {obs.shape} and {skill.shape}"
            )
        return self._native.act(obs, np.ascontiguousarray(skill, dtype=np.int64))

    def eval_graphs_episodes(self, episodes, seed):
        """The episodes ``skild eval graphs --checkpoint PATH --episodes N --seed S`` plays, from
        the same evaluation code: a dict of arrays over their steps (``obs``, ``skill``,
        ``action``, ``episode``, ``step``)."""
        return self._native.eval_graphs_episodes(int(episodes), int(seed))


def load_skills(path):
    """The frozen skill policies of the released set in folder ``path``."""
    return Skills(path)
