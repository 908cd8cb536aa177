"""One folder a LeRobot policy type: each type's config, registration and adapter live in its own
folder on the shared ``policies/lerobot/`` base, and a fourth type is one folder and one entry point."""

from __future__ import annotations

from importlib.metadata import entry_points

import pytest
import torch
from lerobot_test_data import ACTION_DIM, CHUNK, STATE_DIM, make_stats

from barrierflow.config import load_recipe
from barrierflow.config.policy import GROUP, policy_type
from barrierflow.policies.lerobot import (
    LeRobotConfig,
    LeRobotFlowPolicy,
    adapter_class,
    from_lerobot,
    lerobot_types,
    make_processors,
    make_tiny_policy,
)

BUILTIN = ("pi0", "pi05", "smolvla")

# A third-party package: its LeRobot side (a policy type LeRobot finds by its naming convention,
# here π0.5 under another name) and its barrierflow side (config.py, modeling.py), one folder.
THIRD_PARTY = {
    "configuration_toy_vla.py": '''
from dataclasses import dataclass

from lerobot.configs.policies import PreTrainedConfig
from lerobot.policies.pi05.configuration_pi05 import PI05Config


@PreTrainedConfig.register_subclass("toy_vla")
@dataclass
class ToyVLAConfig(PI05Config):
    pass
''',
    "modeling_toy_vla.py": '''
from lerobot.policies.pi05.modeling_pi05 import PI05Policy

from toy_vla.configuration_toy_vla import ToyVLAConfig


class ToyVLAPolicy(PI05Policy):
    config_class = ToyVLAConfig
    name = "toy_vla"
''',
    "config.py": '''
from dataclasses import dataclass
from typing import ClassVar

from barrierflow.policies.lerobot.config import LeRobotConfig, lerobot_policy_type


@dataclass
class ToyVLA(LeRobotConfig):
    adapter: ClassVar[str] = "toy_vla.modeling:ToyVLAFlowPolicy"

    type: str = "toy_vla"


POLICY = lerobot_policy_type(ToyVLA)
''',
    "modeling.py": '''
import toy_vla.modeling_toy_vla  # noqa: F401  (LeRobot's side of the type, registered on import)
from barrierflow.policies.pi05.modeling import PI05FlowPolicy


class ToyVLAFlowPolicy(PI05FlowPolicy):
    """π0.5's conventions under the type name toy_vla."""
''',
}


@pytest.mark.parametrize("kind", BUILTIN)
def test_each_lerobot_type_is_its_own_folder(kind):
    """Bug caught: π0, π0.5 and SmolVLA shared one config class and one adapter table in
    policies/lerobot/. Each type's entry point, config class and adapter now lie in its own folder,
    trained and loaded by the builders of the shared base."""
    entry = {ep.name: ep.value for ep in entry_points(group=GROUP)}[kind]
    registered = policy_type(kind)
    adapter = adapter_class(kind, "test")
    assert entry == f"barrierflow.policies.{kind}.config:POLICY"
    assert registered.config.__module__ == f"barrierflow.policies.{kind}.config"
    assert issubclass(registered.config, LeRobotConfig) and registered.config().type == kind
    assert adapter.__module__ == f"barrierflow.policies.{kind}.modeling" and issubclass(adapter, LeRobotFlowPolicy)
    assert registered.module.startswith("barrierflow.policies.lerobot.")
    assert registered.loader.startswith("barrierflow.policies.lerobot.")


def test_builtin_lerobot_types_have_distinct_configs():
    assert lerobot_types() == sorted(BUILTIN)
    assert len({policy_type(kind).config for kind in BUILTIN}) == len(BUILTIN)


def test_a_policy_of_no_registered_lerobot_type_is_refused_by_name():
    with pytest.raises(ValueError, match=r"type='native' is not a registered LeRobot policy type; .*'smolvla'"):
        adapter_class("native", "policy")
    with pytest.raises(ValueError, match=r"policy \(Linear\): type=None is not a registered LeRobot"):
        from_lerobot(torch.nn.Linear(1, 1))


def test_a_fourth_lerobot_type_is_one_folder_and_one_entry_point(
    install_entry_points, tiny_policies, tokenizer, observation
):
    """A third-party LeRobot flow policy: its folder and one entry point line make recipes type
    it, the shared base build its tiny variant and the Sampler reproduce LeRobot's own sampling."""
    site = install_entry_points({"toy_vla": "toy_vla.config:POLICY"})
    (site / "toy_vla").mkdir()
    (site / "toy_vla" / "__init__.py").write_text("")
    for name, source in THIRD_PARTY.items():
        (site / "toy_vla" / name).write_text(source)

    assert "toy_vla" in lerobot_types()
    config = load_recipe("so101_pick_place", ["policy.type=toy_vla", "policy.train_expert_only=true"]).policy
    assert type(config).__module__ == "toy_vla.config" and config.train_expert_only
    assert adapter_class("toy_vla", "test").__module__ == "toy_vla.modeling"

    policy = make_tiny_policy("toy_vla", ACTION_DIM, STATE_DIM, CHUNK)
    assert type(policy).__name__ == "ToyVLAPolicy"
    pre, post = make_processors(tiny_policies["pi05"], make_stats(), tokenizer)  # π0.5's pipelines
    flow = from_lerobot(policy, preprocessor=pre, postprocessor=post)
    assert type(flow).__name__ == "ToyVLAFlowPolicy"
    noise = torch.randn(2, *flow.chunk_shape, generator=torch.Generator().manual_seed(5))
    ours, _ = flow.sampler().sample(observation=observation, z0=noise.clone())
    theirs = policy.predict_action_chunk(dict(flow.preprocess(observation)), noise=noise.clone())
    assert theirs.abs().max() > 0.1  # a real, non-degenerate output
    torch.testing.assert_close(ours[..., :ACTION_DIM], theirs, atol=1e-5, rtol=0)
