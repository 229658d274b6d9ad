"""Released skill sets from Python: the skill networks acting through ``load_skills`` give the
actions that ``skild eval graphs`` takes in the same episodes, and bad skills or observations
are refused by name."""

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import skild_envs
from conftest import REPO_ROOT

SETS = ["cleaning_car-skild-gt-100k-s0", "cleaning_car-diayn-gt-100k-s0"]
EPISODES, SEED = 2, 7


def skild_binary():
    """The `skild` binary: SKILD_BIN, else the one the workspace build left in target/."""
    if os.environ.get("SKILD_BIN"):
        return Path(os.environ["SKILD_BIN"])
    for profile in ("release", "debug"):
        path = REPO_ROOT / "target" / profile / "skild"
        if path.is_file():
            return path
    found = shutil.which("skild")
    return Path(found) if found else None


@pytest.mark.parametrize("name", SETS)
def test_act_gives_the_actions_of_the_evaluation(models_dir, name):
    skills = skild_envs.load_skills(models_dir / name)
    assert skills.env_id == "cleaning_car"
    played = skills.eval_graphs_episodes(EPISODES, SEED)
    steps = EPISODES * 300
    assert played["obs"].shape == (steps, 142) and played["skill"].shape == (steps, 4)
    history = skills.history()
    assert history.shape[1] == 2 and len(skills.history_text()) == len(history)
    if skills.method == "skild":
        # Random skills of `eval graphs` are rows of the set's history.
        rows = {tuple(r) for r in history.tolist()}
        assert {tuple(r) for r in played["skill"][:, :2].tolist()} <= rows
    # One batched call over every step of both episodes.
    actions = skills.act(played["obs"], played["skill"])
    np.testing.assert_array_equal(actions, played["action"])
    # The skills do not all act alike: the skill row matters.
    other = played["skill"].copy()
    other[:, 2] = (other[:, 2] + 1) % skills.num_z
    if skills.method == "skild":
        other[:, 0] = (other[:, 0] + 1) % skills.num_factor_nets
    assert (skills.act(played["obs"], other) != played["action"]).any()


@pytest.mark.parametrize("name", SETS)
def test_the_episodes_are_those_skild_eval_records(models_dir, tmp_path, name):
    binary = skild_binary()
    if binary is None:
        pytest.fail("no skild binary: build it (cargo build) or set SKILD_BIN")
    record = tmp_path / "eval.jsonl"
    subprocess.run(
        [str(binary), "eval", "graphs", "--checkpoint", str(models_dir / name),
         "--episodes", str(EPISODES), "--seed", str(SEED), "--record", str(record)],
        check=True, capture_output=True, env={**os.environ, "NO_COLOR": "1"},
    )
    with open(record) as f:
        recorded = [json.loads(line) for line in f]
    assert len(recorded) == EPISODES
    skills = skild_envs.load_skills(models_dir / name)
    played = skills.eval_graphs_episodes(EPISODES, SEED)
    actions = skills.act(played["obs"], played["skill"])
    for i, episode in enumerate(recorded):
        mine = played["episode"] == i
        np.testing.assert_array_equal(played["step"][mine], np.arange(300))
        np.testing.assert_array_equal(actions[mine], [s["action"] for s in episode["steps"]])
        flat = np.array([episode["initial_flat_obs"]] + [s["flat_obs"] for s in episode["steps"][:-1]])
        np.testing.assert_array_equal(played["obs"][mine], flat.astype(np.float32))


def test_bad_skills_and_observations_are_value_errors(models_dir):
    skills = skild_envs.load_skills(models_dir / SETS[0])
    env = skild_envs.make_vec("cleaning_car", 2, seed=0)
    obs, _ = env.reset()
    good = np.array([[0, 1, 0, 0], [1, 3, 0, 0]])
    assert skills.act(obs, good).shape == (2,)
    with pytest.raises(ValueError, match=r"skills for cleaning_car: skill row 1: factor must be in 0\.\.6, got 6"):
        skills.act(obs, np.array([[0, 1, 0, 0], [6, 1, 0, 0]]))
    with pytest.raises(ValueError, match=r"z must be in 0\.\.\d+, got 99"):
        skills.act(obs, np.array([[0, 1, 99, 0], [0, 1, 0, 0]]))
    with pytest.raises(ValueError, match=r"skill must have shape \(2, 4\)"):
        skills.act(obs, good[:, :3])
    with pytest.raises(ValueError, match=r"obs must be \(B, D\) and skill \(B, 4\); got shapes \(2, 1, 142\)"):
        skills.act(obs[:, None], good)
    with pytest.raises(ValueError, match=r"obs must have shape \(B, 142\), got \(2, 58\)"):
        skills.act(obs[:, :58], good)
    with pytest.raises(ValueError, match=r"obs row 0 is not one-hot in variable 0"):
        skills.act(np.zeros_like(obs), good)
    with pytest.raises(ValueError, match=r"skill must be integers"):
        skills.act(obs, good.astype(np.float64))
    with pytest.raises(ValueError, match=r"skill set .*no-such-set"):
        skild_envs.load_skills(models_dir / "no-such-set")
