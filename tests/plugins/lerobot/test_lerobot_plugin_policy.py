"""The barrierflow_safe policy type: certified chunks, LeRobot's own loading, save/load, the stop."""

from __future__ import annotations

import json

import pytest
import torch
from lerobot_plugin_data import CHUNK, REST, ZONE, zone_h

from barrierflow.policies.lerobot import load_lerobot_policy


def _processors(directory):
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.factory import make_pre_post_processors

    return make_pre_post_processors(PreTrainedConfig.from_pretrained(str(directory)), pretrained_path=str(directory))


def _noise(seed=0, batch=1):
    return torch.randn(batch, CHUNK, 32, generator=torch.Generator().manual_seed(seed))


def test_lerobot_discovers_the_plugin_by_distribution_name(monkeypatch, tmp_path):
    """LeRobot's own plugin import finds this distribution by name; its naming conventions find both classes."""
    from lerobot.policies.factory import get_policy_class
    from lerobot.robots import RobotConfig
    from lerobot.robots.utils import make_robot_from_config
    from lerobot.utils import import_utils

    imported = []
    real_import = import_utils.importlib.import_module

    def spy(name, *args):
        imported.append(name)
        return real_import(name, *args)

    monkeypatch.setattr(import_utils.importlib, "import_module", spy)
    import_utils.register_third_party_plugins()
    assert "lerobot_policy_barrierflow" in imported
    robots = [
        make_robot_from_config(RobotConfig.get_choice_class(name)(calibration_dir=tmp_path))
        for name in ("barrierflow_so101_sim", "barrierflow_qarm_sim")
    ]
    assert get_policy_class("barrierflow_safe").__name__ == "BarrierflowSafePolicy"
    assert [type(robot).__name__ for robot in robots] == ["SO101Sim", "QArmSim"]


def test_certified_chunks_stay_out_of_the_zone_where_the_wrapped_policy_enters(safe_dir, base_dir, raw_observation):
    from lerobot.policies.factory import get_policy_class

    policy = get_policy_class("barrierflow_safe").from_pretrained(str(safe_dir))
    base = load_lerobot_policy(base_dir)
    pre, post = _processors(safe_dir)
    batch = pre(dict(raw_observation))
    noise = _noise(batch=1)
    free = post(base.predict_action_chunk(batch, noise=noise.clone()))
    safe = post(policy.predict_action_chunk(batch, noise=noise.clone()))
    assert free.shape == safe.shape == (1, CHUNK, len(REST))
    assert zone_h(free).min() < -1e-3  # unfiltered: the tool goes into the sphere (MuJoCo's kinematics)
    assert zone_h(safe).min() >= -1e-9  # certified: every waypoint outside
    assert policy.safety_report["rejected_chunks"] == 0
    # the certificate the sampler reports agrees with MuJoCo (the inflated zone is what CBF-FM keeps out of)
    assert float(policy.last_trace.summary["min_h_end"].min()) >= 0


def test_without_filters_it_is_the_wrapped_policy(base_dir, raw_observation):
    """Same checkpoint, same noise, safety off: LeRobot's own π0 chunk through barrierflow's one Sampler."""
    from lerobot_policy_barrierflow import SafetySection
    from lerobot_policy_barrierflow.modeling_barrierflow_safe import BarrierflowSafePolicy

    off = SafetySection(cbf_fm=False, e2e=False)
    policy = BarrierflowSafePolicy.wrap(base_dir, off)
    pre, _ = policy.processors
    batch = pre(dict(raw_observation))
    noise = _noise(seed=4)
    ours = policy.predict_action_chunk(batch, noise=noise.clone())
    theirs = policy.base.predict_action_chunk(batch, noise=noise.clone())
    torch.testing.assert_close(ours, theirs, atol=1e-4, rtol=1e-4)
    # select_action queues n_action_steps of the chunk, like the wrapped policy
    first = policy.select_action(batch, noise=noise.clone())
    torch.testing.assert_close(first, theirs[:, 0], atol=1e-4, rtol=1e-4)
    assert len(policy._queue) == policy.config.n_action_steps - 1
    policy.reset()
    assert len(policy._queue) == 0


@pytest.mark.parametrize("kind", ["pi0", "smolvla"])
def test_save_and_load_round_trip(kind, request, safety, tmp_path, raw_observation):
    from lerobot_policy_barrierflow.modeling_barrierflow_safe import BarrierflowSafePolicy

    base_dir = request.getfixturevalue("base_dir" if kind == "pi0" else "smolvla_dir")
    policy = BarrierflowSafePolicy.wrap(base_dir, safety)
    policy.save_pretrained(tmp_path / "safe")
    loaded = BarrierflowSafePolicy.from_pretrained(tmp_path / "safe")
    saved = json.loads((tmp_path / "safe" / "config.json").read_text())
    assert saved["type"] == "barrierflow_safe" and saved["base_type"] == kind
    assert saved["safety"]["barriers"] == [ZONE] and saved["safety"]["e2e"] is True
    assert loaded.config.safety == policy.config.safety
    ours, theirs = policy.state_dict(), loaded.state_dict()
    assert ours.keys() == theirs.keys()
    assert all(torch.equal(ours[k], theirs[k]) for k in ours)
    pre, _ = _processors(tmp_path / "safe")  # LeRobot's own loader finds processors and tokenizer offline
    batch = pre(dict(raw_observation))
    before = policy.predict_action_chunk(batch, noise=_noise(seed=5))
    torch.testing.assert_close(before, loaded.predict_action_chunk(batch, noise=_noise(seed=5)))
    loaded.save_pretrained(tmp_path / "again")  # re-saving a loaded policy keeps its processors
    names = {d: sorted(p.name for p in (tmp_path / d).iterdir()) for d in ("safe", "again")}
    assert names["again"] == names["safe"]
    (tmp_path / "safe" / "tokenizer").rename(tmp_path / "moved")  # "again" needs nothing from "safe"
    _processors(tmp_path / "again")
    assert BarrierflowSafePolicy.from_pretrained(tmp_path / "again").state_dict().keys() == ours.keys()


def test_rtc_is_refused_clearly(safe_dir, raw_observation):
    from lerobot.rollout.inference.rtc import supports_rtc_inference
    from lerobot_policy_barrierflow.modeling_barrierflow_safe import BarrierflowSafePolicy

    policy = BarrierflowSafePolicy.from_pretrained(safe_dir)
    assert not supports_rtc_inference(policy)  # lerobot-rollout --inference.type=rtc stops before the robot moves
    with pytest.raises(NotImplementedError, match="RTC"):
        policy.predict_action_chunk({}, inference_delay=2, prev_chunk_left_over=None)


def test_bad_input_fails_before_anything_moves(base_dir, safety, tmp_path):
    from lerobot_policy_barrierflow import SafetySection
    from lerobot_policy_barrierflow.modeling_barrierflow_safe import BarrierflowSafePolicy

    bad_frame = SafetySection(barriers=[{**ZONE, "frame": "elbow_tip"}])
    with pytest.raises(ValueError, match="frame='elbow_tip'"):
        BarrierflowSafePolicy.wrap(base_dir, bad_frame)
    with pytest.raises(ValueError, match="6 dims, the robot model has 5"):
        BarrierflowSafePolicy.wrap(base_dir, SafetySection(robot="qarm", barriers=[{**ZONE, "frame": "tool"}]))
    with pytest.raises(ValueError, match=r"safety\.condition"):
        BarrierflowSafePolicy.wrap(base_dir, SafetySection(barriers=[ZONE], condition="loose"))
    with pytest.raises(FileNotFoundError, match="not a directory"):
        BarrierflowSafePolicy.wrap(str(tmp_path / "missing"), safety)


def test_nan_from_the_policy_holds_the_measured_state(base_dir, safety, raw_observation, caplog):
    from lerobot_policy_barrierflow.modeling_barrierflow_safe import BarrierflowSafePolicy

    policy = BarrierflowSafePolicy.wrap(base_dir, safety)
    pre, post = policy.processors
    batch = pre(dict(raw_observation))
    with torch.no_grad():
        policy.base.model.action_out_proj.weight[0, 0] = float("nan")
    action = post(policy.select_action(batch))
    torch.testing.assert_close(action, torch.tensor([REST]), atol=1e-3, rtol=0)  # held: the measured state
    report = policy.safety_report
    assert report["rejected_chunks"] == 1 and any("NaN" in why for why in report["reasons"])
    assert "chunk not sent" in caplog.text and "NaN" in caplog.text
    assert len(policy._queue) == 0  # the next tick samples again


def test_relaxed_rows_are_not_sent(base_dir, raw_observation):
    """A from-state velocity box too tight to leave room for the barrier: the chunk is held, counted, logged."""
    from lerobot_policy_barrierflow import SafetySection
    from lerobot_policy_barrierflow.modeling_barrierflow_safe import BarrierflowSafePolicy

    boxed = SafetySection(
        barriers=[ZONE], terms=[{"type": "velocity_box", "vmin": -1.0, "vmax": 1.0, "dt": 1 / 30, "from_state": True}]
    )
    policy = BarrierflowSafePolicy.wrap(base_dir, boxed)
    pre, post = policy.processors
    # start right next to the zone: the policy pulls into it faster than 1 deg/s lets the barrier push back
    raw_observation["observation.state"] = torch.tensor([[0.0, -45.0, 12.0, 72.0, 0.0, 50.0]])
    batch = pre(dict(raw_observation))
    first = post(policy.select_action(batch))
    torch.testing.assert_close(first, raw_observation["observation.state"], atol=1e-3, rtol=0)
    assert policy.safety_report["rejected_chunks"] >= 1
    report = policy.safety_report
    assert report["chunks"] == report["rejected_chunks"] == 1
    assert any("relaxed" in why for why in report["reasons"])


def test_wrap_command_takes_the_recipe_safety_section(base_dir, tmp_path):
    from lerobot_policy_barrierflow.wrap import main

    from barrierflow.config import load_recipe

    assert main([str(base_dir), str(tmp_path / "safe"), "--e2e", "--set", "safety.alpha=3"]) == 0
    saved = json.loads((tmp_path / "safe" / "config.json").read_text())["safety"]
    recipe = load_recipe("so101_pick_place").safety
    assert saved["barriers"] == recipe.barriers and saved["terms"] == recipe.terms
    assert (saved["alpha"], saved["kappa"], saved["inflate"]) == (3.0, recipe.kappa, recipe.inflate)
    assert saved["cbf_fm"] is True and saved["e2e"] is True


def test_wrap_command_reports_user_errors_without_a_traceback(tmp_path, capsys, monkeypatch):
    """Bug caught: a missing folder, an unknown recipe and an unreachable hub id each ended in a Python traceback
    (exit 1); they are one ``error:`` line and exit 2, as in ``barrierflow``. A bug keeps its traceback."""
    from lerobot_policy_barrierflow import wrap

    out = str(tmp_path / "safe")
    missing = str(tmp_path / "missing")
    blocker = tmp_path / "file"
    blocker.write_text("")
    for argv, names in [([missing, out], (missing, "config.json")),
                        ([missing, out, "--recipe", "nope"], ("recipe 'nope'", "known recipes")),
                        (["barrierflow-tests/no-such-policy", out], ("barrierflow-tests/no-such-policy", "hub")),
                        ([missing, out, "--tokenizer", missing], ("--tokenizer", missing)),
                        ([missing, str(blocker / "safe")], (str(blocker), "not a writable directory"))]:
        assert wrap.main(argv) == 2, argv
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert lines[-1].startswith("error: ") and all(n in lines[-1] for n in names), err
        assert "Traceback" not in err
    assert not (tmp_path / "safe").exists()

    def bug(*args, **kwargs):
        raise RuntimeError("a bug")

    monkeypatch.setattr(wrap, "load_recipe", bug)
    with pytest.raises(RuntimeError, match="a bug"):
        wrap.main([missing, out])


def test_a_later_uncertifiable_chunk_holds_the_last_sent_command(base_dir, safety, raw_observation, caplog):
    """After commands were sent, a chunk without certificate repeats the last one sent (not the measured state)."""
    from lerobot_policy_barrierflow.modeling_barrierflow_safe import BarrierflowSafePolicy

    policy = BarrierflowSafePolicy.wrap(base_dir, safety, n_action_steps=1)
    pre, post = policy.processors
    batch = pre(dict(raw_observation))
    sent = post(policy.select_action(batch))
    assert policy.safety_report["rejected_chunks"] == 0
    assert (sent - torch.tensor([REST])).abs().max() > 1.0  # the policy moved away from the measured state
    with torch.no_grad():
        policy.base.model.action_out_proj.weight[0, 0] = float("nan")
    held = post(policy.select_action(batch))
    torch.testing.assert_close(held, sent, atol=1e-4, rtol=0)
    report = policy.safety_report
    assert report["chunks"] == 2 and report["rejected_chunks"] == 1
    assert "chunk not sent" in caplog.text
