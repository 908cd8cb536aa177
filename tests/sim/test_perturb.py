"""Collection under perturbation (``dataset.filtered_fraction``, ``dataset.action_noise``): the arm
visits other states, the recorded action stays the expert's own command."""

from __future__ import annotations

import math

import numpy as np
import pytest

from barrierflow.config import load_recipe
from barrierflow.config.base import ConfigError
from barrierflow.sim.collect import collect, make_env, run_episode
from barrierflow.sim.experts import make_expert
from barrierflow.sim.perturb import Perturbation


@pytest.fixture(autouse=True)
def _offline(monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")


def _expert_run(recipe, seed, execution=None):
    env = make_env(recipe)
    frames, summary = run_episode(env, make_expert(env), seed, execution=execution)
    env.close()
    return frames, summary


@pytest.mark.parametrize("kind", ["e2e_cbf", "cbf_fm"])
def test_filtered_episode_keeps_the_expert_labels_and_executes_safely(kind) -> None:
    """QArm's expert swings across the wall; executed through the E2E-CBF filter (each command) or
    the recipe's CBF-FM (on the expert's upcoming chunk, receding horizon) the same episode stays
    behind it (MuJoCo's own h), succeeds, and records exactly the clean run's commands (the QArm
    expert's plan does not depend on the measured state)."""
    recipe = load_recipe(
        "qarm_table_cleanup", ["dataset.filtered_fraction=1.0", f"dataset.filter={kind}", "dataset.action_noise=0.0"]
    )
    seed = 3
    clean, clean_summary = _expert_run(recipe, seed)
    env = make_env(recipe)
    expert = make_expert(env)
    execution = Perturbation(recipe).for_episode(seed, expert)
    assert execution is not None and execution.filtered
    filtered, summary = run_episode(env, expert, seed, execution=execution)
    env.close()
    assert clean_summary["h_min"] < 0 < summary["h_min"]
    assert summary["success"] and summary["filtered"] and not clean_summary["filtered"]
    labels = np.stack([f["action"] for f in filtered])
    np.testing.assert_array_equal(labels, np.stack([f["action"] for f in clean])[: len(labels)])
    states = np.stack([f["obs"]["agent_pos"] for f in filtered])
    clean_states = np.stack([f["obs"]["agent_pos"] for f in clean])[: len(states)]
    assert np.abs(states - clean_states).max() > 0.05  # rad: the filter held the arm elsewhere


def test_upcoming_commands_do_not_advance_the_expert() -> None:
    """The chunk the CBF-FM filter plans on is what the expert will command next, step for step."""
    from barrierflow.sim.perturb import upcoming_commands

    recipe = load_recipe("qarm_table_cleanup")
    env = make_env(recipe)
    env.reset(seed=1)
    expert = make_expert(env)
    expert.reset()
    for _ in range(40):  # into the plan: segment boundaries lie ahead
        expert.act()
    ahead = upcoming_commands(expert, 25)
    np.testing.assert_array_equal(ahead, np.stack([expert.act() for _ in range(25)]).astype(np.float64))
    env.close()


def test_which_episodes_are_filtered_is_a_function_of_the_seed() -> None:
    recipe = load_recipe("qarm_table_cleanup", ["dataset.filtered_fraction=0.3", "dataset.action_noise=0.0"])
    a, b = Perturbation(recipe), Perturbation(recipe)
    picks = [a.for_episode(s).filtered for s in range(400)]
    assert picks == [b.for_episode(s).filtered for s in range(400)]
    # binomial(400, 0.3): mean 120, std 9.2 -> a 4-sigma band
    assert 83 <= sum(picks) <= 157
    unperturbed = load_recipe("qarm_table_cleanup", ["dataset.filtered_fraction=0.0", "dataset.action_noise=0.0"])
    assert Perturbation(unperturbed).for_episode(0) is None


def test_action_noise_is_an_ornstein_uhlenbeck_offset_on_the_arm_only() -> None:
    """Stationary std = action_noise, lag-1 correlation = exp(-1/(fps·tau)), gripper untouched."""
    recipe = load_recipe("so101_pick_place", ["dataset.action_noise=2.0", "dataset.action_noise_tau=0.2"])
    execution = Perturbation(recipe).for_episode(7)
    assert execution is not None and not execution.filtered
    command = np.array([0.0, -90.0, 45.0, 90.0, 0.0, 50.0])
    offsets = np.stack([execution(command, command) - command for _ in range(20000)])
    np.testing.assert_array_equal(offsets[:, -1], 0.0)
    arm = offsets[:, :-1]
    assert np.allclose(arm.std(axis=0), 2.0, rtol=0.1)
    rho = np.mean([np.corrcoef(arm[:-1, j], arm[1:, j])[0, 1] for j in range(arm.shape[1])])
    assert rho == pytest.approx(math.exp(-1.0 / (30 * 0.2)), abs=0.02)
    again = Perturbation(recipe).for_episode(7)
    np.testing.assert_array_equal(again(command, command) - command, offsets[0])


def test_collect_writes_expert_labels_from_filtered_states(tmp_path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    recipe = load_recipe(
        "qarm_table_cleanup",
        ["dataset.filtered_fraction=1.0", "dataset.action_noise=0.0", "dataset.image_writer_threads=0"],
    )
    res = collect(recipe, tmp_path / "ds", episodes=1)
    assert res.new_episodes == 1 and res.filtered == 1 and res.as_dict()["filtered_episodes"] == 1
    assert res.violating == 0
    seed = res.per_episode[0]["seed"]
    clean, _ = _expert_run(recipe, seed)
    ds = LeRobotDataset("barrierflow/qarm_table_cleanup", root=tmp_path / "ds")
    actions = np.stack([ds[i]["action"].numpy() for i in range(len(ds))])
    np.testing.assert_allclose(actions, np.stack([f["action"] for f in clean])[: len(actions)], atol=1e-6)


@pytest.mark.parametrize(
    ("override", "name"),
    [
        ("dataset.filtered_fraction=1.5", "dataset.filtered_fraction"),
        ("dataset.action_noise=-1", "dataset.action_noise"),
        ("dataset.action_noise_tau=0", "dataset.action_noise_tau"),
        ("dataset.filter=qp", "dataset.filter"),
    ],
)
def test_bad_perturbation_settings_are_named(override, name) -> None:
    with pytest.raises(ConfigError, match=name):
        load_recipe("qarm_table_cleanup", [override])


def test_filtering_needs_a_barrier() -> None:
    overrides = ["dataset.filtered_fraction=1.0", "safety.method=none", "safety.barriers=[]"]
    recipe = load_recipe("qarm_table_cleanup", overrides)
    with pytest.raises(ValueError, match="filtered_fraction"):
        Perturbation(recipe).for_episode(0)
