"""Policies by registry: every policy type is one registration, recipes written for the former
flat config still load, and a type registered from outside barrierflow trains and loads."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest
import torch

from barrierflow.config import ConfigError, Recipe, from_dict, load_recipe, to_dict
from barrierflow.config.policy import PolicyConfig, PolicyType, policy_type, policy_types, register_policy

ROOT = Path(__file__).resolve().parents[2]


@dataclass
class ToyConfig(PolicyConfig):
    """A third-party policy's config."""

    type: str = "toy"
    width: int = 3


BUILT: list = []


def build_toy(config: ToyConfig, meta) -> str:
    BUILT.append((config.width, meta))
    return f"module of width {config.width}"


def load_toy(config: ToyConfig, checkpoint, pretrained=None) -> str:
    return f"policy from {checkpoint}"


TOY = PolicyType("toy", ToyConfig, "test_policy_registry:build_toy", "test_policy_registry:load_toy")


@pytest.fixture(params=["entry_point", "in_process"])
def toy(request, install_entry_points):
    """The toy type, declared as a third-party package's entry point or by register_policy."""
    from barrierflow.config.policy import unregister_policy

    if request.param == "entry_point":
        install_entry_points({"toy": "test_policy_registry:TOY"})
        yield TOY
        return
    yield register_policy(TOY)
    unregister_policy("toy")


def test_builtin_types_are_entry_points():
    assert {"native", "pi0", "pi05", "smolvla", "planner"} <= set(policy_types())
    configs = {name: policy_type(name).config.__name__ for name in ("native", "pi0", "smolvla", "planner")}
    assert configs == {"native": "NativeConfig", "pi0": "PI0Config", "smolvla": "SmolVLAConfig",
                       "planner": "PlannerConfig"}


def test_shipped_recipes_and_maze_checkpoint_load_through_the_registry():
    """The shipped recipes load unchanged; the maze checkpoint loads through the planner's
    registered loader to the very weights its own loader reads."""
    from barrierflow.policies.planner.module import load_planner

    kinds = {name: type(load_recipe(name).policy).__name__ for name in ("so101_pick_place", "qarm_table_cleanup",
                                                                         "maze2d")}
    assert kinds == {"so101_pick_place": "NativeConfig", "qarm_table_cleanup": "NativeConfig",
                     "maze2d": "PlannerConfig"}
    recipe = load_recipe("maze2d")
    via_registry = policy_type(recipe.policy.type).load(recipe.policy, ROOT / "checkpoints" / "maze2d")
    direct = load_planner(ROOT / "checkpoints" / "maze2d")
    a, b = via_registry.net.state_dict(), direct.net.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_former_flat_configs_load_and_pi0_ignores_native_fields():
    """Bug caught: one flat PolicyConfig validated native-only fields for π0 (d_model=33 with
    n_heads=4 refused a π0 recipe). A run config written by that flat config still loads, to
    the same typed config as today's recipe."""
    pi0 = load_recipe("so101_pick_place", ["policy.type=pi0", "policy.d_model=33"]).policy
    assert type(pi0).__name__ == "PI0Config" and not hasattr(pi0, "d_model")
    with pytest.raises(ConfigError, match="divisible by n_heads"):
        load_recipe("so101_pick_place", ["policy.d_model=33"])
    recipe = load_recipe("so101_pick_place")
    flat = to_dict(recipe)
    flat["policy"].update(pretrained_path=None, tokenizer_path=None, max_action_dim=None, max_state_dim=None,
                          freeze_vision_encoder=True, train_expert_only=False, dtype="float32", overrides={})
    assert to_dict(from_dict(Recipe, flat)) == to_dict(recipe)


def test_a_policy_registered_from_outside_trains_and_loads(toy, tmp_path):
    """A new policy is one config class and one registration (an entry point of its package, or
    register_policy): recipes type it, fit builds its module and eval loads it through the
    registry, with no barrierflow code naming it."""
    from barrierflow.evaluation.runner import load_policy
    from barrierflow.training.fit import build_module

    assert "toy" in policy_types() and policy_type("toy") == TOY

    recipe = load_recipe("so101_pick_place", ["policy.type=toy", "policy.width=7"])
    assert isinstance(recipe.policy, ToyConfig) and recipe.policy.width == 7
    assert build_module(recipe, "META") == "module of width 7" and BUILT[-1] == (7, "META")
    assert load_policy(recipe, tmp_path, None) == f"policy from {tmp_path}"
    with pytest.raises(ConfigError, match=r"policy.depth: unknown key for ToyConfig; valid keys: .*'width'"):
        load_recipe("so101_pick_place", ["policy.type=toy", "policy.depth=2"])


def test_unknown_type_lists_the_registered_ones():
    with pytest.raises(ConfigError, match=r"policy.type: expected one of the registered policy types \[.*'native'"):
        load_recipe("so101_pick_place", ["policy.type=diffusion"])
