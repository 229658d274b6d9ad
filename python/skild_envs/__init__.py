"""skild's factored environments from Python.

- ``make_vec(env_id, num_envs, seed)``: a ``gymnasium.vector.VectorEnv`` stepped in Rust, with
  the ground-truth factor graph, every task's reward and success and the factor layout in
  ``info``.
- ``gymnasium.make("skild/CleaningCar-v0")`` (and the ids in ``GYM_IDS``): single envs.
- ``load_skills("models/NAME")``: the frozen skill policies of a released skill set.
"""

import gymnasium

from ._native import ENV_IDS
from .layout import EnvLayout, env_layout
from .single import SkildEnv
from .skills import Skills, load_skills
from .vector import SkildVectorEnv, make_vec

# gymnasium id -> skild env id.
GYM_IDS = {
    "skild/InstallingPrinter-v0": "installing_printer",
    "skild/Thawing-v0": "thawing",
    "skild/CleaningCar-v0": "cleaning_car",
    "skild/Minecraft2D-v0": "minecraft2d",
}

for _gym_id, _env_id in GYM_IDS.items():
    if _gym_id not in gymnasium.registry:
        gymnasium.register(
            id=_gym_id,
            entry_point="skild_envs.single:SkildEnv",
            vector_entry_point="skild_envs.vector:SkildVectorEnv",
            kwargs={"env_id": _env_id},
        )

__all__ = [
    "ENV_IDS",
    "GYM_IDS",
    "EnvLayout",
    "SkildEnv",
    "SkildVectorEnv",
    "Skills",
    "env_layout",
    "load_skills",
    "make_vec",
]
