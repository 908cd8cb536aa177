"""LeRobot's own ``lerobot-eval`` runs the safe tiny π0 on the ``barrierflow_so101`` env type.

The env plugin (``lerobot_env_barrierflow``) is found by LeRobot's third-party import; its
episode log records the executed joints and the simulator's barrier values. The zone's h is
recomputed here from MuJoCo's kinematics of those joints: the unfiltered policy (same
checkpoint, ``--policy.safety.cbf_fm=false``) enters the sphere, the safe one never does.
"""

from __future__ import annotations

import json
import math
import sys

import numpy as np
import pytest
import torch
from lerobot_plugin_data import ZONE, zone_h

EPISODE_STEPS = 24  # the unfiltered tiny π0 reaches the zone within ~7 control steps


def _eval(monkeypatch, policy_dir, tmp_path, name, episodes, *extra):
    from lerobot.scripts import lerobot_eval

    log_path = tmp_path / f"{name}.json"
    argv = [
        "lerobot-eval", f"--policy.path={policy_dir}", "--policy.device=cpu", "--env.type=barrierflow_so101",
        f"--eval.n_episodes={episodes}", "--eval.batch_size=1", "--env.observation_height=32",
        "--env.observation_width=32", f"--env.episode_length={EPISODE_STEPS}", f"--env.barriers=[{json.dumps(ZONE)}]",
        "--env.scenarios=[distractor]", "--seed=0", f"--env.log_path={log_path}", f"--output_dir={tmp_path / name}",
        *extra,
    ]
    monkeypatch.setattr(sys, "argv", argv)
    lerobot_eval.main()
    return json.loads(log_path.read_text()), json.loads((tmp_path / name / "eval_info.json").read_text())


def _mujoco_h(log: dict) -> list[np.ndarray]:
    """Per episode: h of every executed step, from MuJoCo's kinematics of the logged joints; checked against the log."""
    out = []
    for episode in log["episodes"]:
        h = zone_h(torch.tensor(episode["joints"], dtype=torch.float64))
        np.testing.assert_allclose(h, [step["sphere_0"] for step in episode["h"]], atol=1e-7)
        out.append(h)
    return out


def test_eval_keeps_the_arm_out_where_the_unfiltered_policy_enters(monkeypatch, tmp_path, safe_dir, spy):
    free_log, _ = _eval(
        monkeypatch, safe_dir, tmp_path, "free", 1, "--policy.safety.cbf_fm=false", "--policy.safety.e2e=false"
    )
    assert min(h.min() for h in _mujoco_h(free_log)) < 0  # the tool went into the sphere

    log, info = _eval(monkeypatch, safe_dir, tmp_path, "safe", 2)
    episodes = log["episodes"]
    assert [e["seed"] for e in episodes] == [0, 1] and all(e["steps"] == EPISODE_STEPS for e in episodes)
    assert all(h.min() >= 0 for h in _mujoco_h(log))  # every executed step outside the sphere
    assert all(e["min_h"] >= 0 and e["steps"] == EPISODE_STEPS for e in episodes)  # EpisodeSafety, from reset on
    # LeRobot's own per-episode metrics, written by lerobot-eval
    metrics = info["per_task"][0]["metrics"]
    assert len(metrics["successes"]) == len(metrics["sum_rewards"]) == 2 and info["overall"]["n_episodes"] == 2
    # every chunk the safe policy sampled carried a certificate (one per n_action_steps, reset each episode)
    policy = spy[-1]
    report = policy.safety_report
    assert report["chunks"] == 2 * math.ceil(EPISODE_STEPS / policy.config.n_action_steps)
    assert report["rejected_chunks"] == 0


def test_env_types_have_lerobot_observation_layout(tmp_path):
    """Both env types build through LeRobot's factory; preprocess_observation maps them to the policy keys."""
    from lerobot.envs import EnvConfig
    from lerobot.envs.factory import make_env
    from lerobot.envs.utils import env_to_policy_features, preprocess_observation
    from lerobot.utils import import_utils

    import_utils.register_third_party_plugins()
    for env_type, dof in (("barrierflow_so101", 6), ("barrierflow_qarm", 5)):
        cfg = EnvConfig.get_choice_class(env_type)(
            observation_height=24, observation_width=32, episode_length=2, log_path=str(tmp_path / f"{env_type}.json")
        )
        vec = make_env(cfg, n_envs=1)[env_type][0]
        raw, _ = vec.reset(seed=[0])
        obs = preprocess_observation(raw)
        features = env_to_policy_features(cfg)
        assert set(obs) == set(features) - {"action"}
        assert all(tuple(obs[key].shape[1:]) == tuple(features[key].shape) for key in obs)
        assert obs["observation.images.front"].dtype == torch.float32 and obs["observation.images.front"].max() <= 1
        agent = vec.envs[0].unwrapped
        np.testing.assert_allclose(obs["observation.state"][0].numpy(), agent.agent_pos(), atol=1e-5)
        for _ in range(2):
            _, _, terminated, truncated, info = vec.step(raw["agent_pos"])
        assert "is_success" in info and bool(truncated[0]) and not bool(terminated[0])
        vec.close()
        assert len(json.loads((tmp_path / f"{env_type}.json").read_text())["episodes"][0]["joints"][0]) == dof


def test_bad_env_settings_fail_by_name():
    from lerobot_env_barrierflow import BarrierflowSO101Env

    with pytest.raises(ValueError, match=r"env\.episode_length=0"):
        BarrierflowSO101Env(episode_length=0)
    with pytest.raises(ValueError, match="camera 'top'"):
        BarrierflowSO101Env(cameras=["top"]).create_envs(1)["barrierflow_so101"][0].reset(seed=[0])


def test_env_types_sense_late_and_noisy_as_the_recipes_do():
    """Bug caught: the LeRobot env types ignoring ``sensing_latency`` / ``state_noise`` (a policy evaluated by
    ``lerobot-eval`` seeing an exact state that ``barrierflow eval`` would not), or accepting bad values."""
    from lerobot.envs import EnvConfig
    from lerobot.utils import import_utils
    from lerobot_env_barrierflow import BarrierflowQArmEnv

    import_utils.register_third_party_plugins()
    cfg = EnvConfig.get_choice_class("barrierflow_qarm")(cameras=[], episode_length=6, sensing_latency=2)
    vec = cfg.create_envs(1)["barrierflow_qarm"][0]
    raw, _ = vec.reset(seed=[0])
    agent = vec.envs[0].unwrapped
    true = [agent.agent_pos().copy()]
    rng = np.random.default_rng(0)
    for _ in range(4):
        action = true[-1] + rng.uniform(-0.05, 0.05, true[-1].shape)
        raw, *_ = vec.step(action[None].astype(np.float32))
        true.append(agent.agent_pos().copy())
        np.testing.assert_allclose(raw["agent_pos"][0], true[max(len(true) - 3, 0)], atol=1e-6)  # two steps late
    vec.close()
    with pytest.raises(ValueError, match=r"env\.sensing_latency=-1"):
        BarrierflowQArmEnv(sensing_latency=-1)
    with pytest.raises(ValueError, match=r"env\.state_noise=nan"):
        BarrierflowQArmEnv(state_noise=float("nan"))
