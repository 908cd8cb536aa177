"""Our loader rebuilds saved policies exactly and refuses corrupted checkpoints loudly."""

from __future__ import annotations

import pytest
import torch
from lerobot_test_data import make_stats
from safetensors.torch import load_file, save_file

from barrierflow.policies import from_lerobot, load_lerobot_policy
from barrierflow.policies.lerobot import (
    CheckpointMismatchError,
    make_processors,
    save_lerobot_policy,
)


@pytest.fixture(scope="module", params=["pi0", "smolvla"])
def saved(request, tiny_policies, tokenizer, tmp_path_factory):
    policy = tiny_policies[request.param]
    pre, post = make_processors(policy, make_stats(), tokenizer)
    directory = tmp_path_factory.mktemp(f"saved_{request.param}")
    save_lerobot_policy(policy, directory, pre, post, tokenizer=tokenizer)
    return request.param, policy, directory


def _corrupt(src, dst, edit):
    import shutil

    shutil.copytree(src, dst)
    state = load_file(str(dst / "model.safetensors"))
    edit(state)
    save_file(state, str(dst / "model.safetensors"))
    return dst


def test_roundtrip_restores_every_tensor(saved):
    kind, policy, directory = saved
    loaded = load_lerobot_policy(directory, type=kind)
    expected = policy.state_dict()
    got = loaded.state_dict()
    assert got.keys() == expected.keys()
    for key, value in expected.items():
        assert torch.equal(got[key], value), key


def test_from_directory_samples_like_the_original(saved, adapters, observation):
    kind, _, directory = saved
    reloaded = from_lerobot(str(directory))  # processors and tokenizer come from the directory
    noise = torch.randn(2, *reloaded.chunk_shape, generator=torch.Generator().manual_seed(11))
    ours, _ = reloaded.sample(observation, noise=noise.clone())
    original, _ = adapters[kind].sample(observation, noise=noise.clone())
    torch.testing.assert_close(ours, original, atol=0, rtol=0)


def test_loading_leaves_no_file_in_the_temp_folder(saved, tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    kind, _, directory = saved
    load_lerobot_policy(directory, type=kind)
    assert list(tmp_path.iterdir()) == []
    assert tempfile.tempdir == str(tmp_path)  # the caller's temp folder is given back


def test_type_mismatch_is_refused(saved):
    kind, _, directory = saved
    with pytest.raises(ValueError, match=f"type='{kind}'"):
        load_lerobot_policy(directory, type="pi05")


def test_removed_key_raises(saved, tmp_path):
    _, _, directory = saved
    victim = "model.action_out_proj.weight"
    bad = _corrupt(directory, tmp_path / "bad", lambda s: s.pop(victim))
    with pytest.raises(CheckpointMismatchError, match=r"1 missing keys \(model\.action_out_proj"):
        load_lerobot_policy(bad)


def test_renamed_key_raises(saved, tmp_path):
    _, _, directory = saved
    bad = _corrupt(
        directory,
        tmp_path / "bad",
        lambda s: s.__setitem__("model.renamed.weight", s.pop("model.action_in_proj.weight")),
    )
    with pytest.raises(CheckpointMismatchError, match=r"missing keys.*unexpected keys.*renamed"):
        load_lerobot_policy(bad)


def test_wrong_shape_raises(saved, tmp_path):
    _, _, directory = saved
    bad = _corrupt(
        directory,
        tmp_path / "bad",
        lambda s: s.__setitem__("model.action_in_proj.bias", torch.zeros(3)),
    )
    with pytest.raises(CheckpointMismatchError, match="wrong shapes"):
        load_lerobot_policy(bad)


def test_hub_id_offline_explains_network(monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(FileNotFoundError, match="need network"):
        load_lerobot_policy("lerobot/pi0_base")
    with pytest.raises(FileNotFoundError, match="not a directory"):
        load_lerobot_policy("./no/such/dir")
