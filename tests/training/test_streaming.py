"""StreamedDataset: the same items as LeRobot's own ``LeRobotDataset.__getitem__``."""

from __future__ import annotations

import pytest
import torch

from barrierflow.training.lerobot_data import load_datasets, open_metadata, split_episodes
from barrierflow.training.streaming import StreamedDataset


@pytest.mark.parametrize(("cache_mb", "decoded_mb"), [(0, 0), (64, 0), (0, 64)])
def test_items_match_lerobot(reach_root, cache_mb, decoded_mb):
    """Bug caught: wrong rows (episode split, row groups), delta indices not clamped to the
    episode or wrong padding flags, images decoded in another layout or scale, a cache that
    returns another row group's images, a kept decoded frame that is another row's or that an
    item's in-place use changed (each pick is read twice)."""
    meta = open_metadata(reach_root)
    deltas = {"action": [0, 1, 2, 5], "observation.state": [-1, 0]}
    train_eps, val_eps = split_episodes(meta.total_episodes, 0.25)
    truth, val_truth = load_datasets(meta, deltas, 0.25)
    for eps, ref in ((train_eps, truth), (val_eps, val_truth)):
        ours = StreamedDataset(meta, eps, deltas, cache_mb=cache_mb, decoded_mb=decoded_mb)
        assert len(ours) == len(ref)
        g = torch.Generator().manual_seed(0)
        picks = [0, len(ref) - 1, *torch.randint(0, len(ref), (25,), generator=g).tolist()]
        for i in picks + picks:
            if decoded_mb:
                for key in meta.image_keys:
                    ours[i][key].mul_(0.5)  # a caller's in-place change must not reach the kept frame
            a, b = ours[i], ref[i]
            assert set(a) == set(b), set(a) ^ set(b)
            for k, v in b.items():
                if isinstance(v, torch.Tensor):
                    assert a[k].dtype == v.dtype and a[k].shape == v.shape, k
                    torch.testing.assert_close(a[k], v, rtol=0, atol=0, msg=k)
                else:
                    assert a[k] == v, k


def test_rejects_bad_arguments(reach_root):
    meta = open_metadata(reach_root)
    with pytest.raises(ValueError, match="cache_mb"):
        StreamedDataset(meta, [0], {}, cache_mb=-1)
    with pytest.raises(ValueError, match="decoded_mb"):
        StreamedDataset(meta, [0], {}, decoded_mb=float("nan"))


def test_fit_streamed_trains_like_cached(reach_root, tmp_path):
    """Bug caught: a streamed epoch that visits other items, in another order or with other
    values than the cached one (the same seed must give the same loss after the same steps)."""
    import json

    import yaml

    from barrierflow.cli.main import main

    recipe = tmp_path / "r.yaml"
    recipe.write_text(yaml.safe_dump({
        "name": "stream",
        "policy": {"type": "native", "chunk_size": 3, "d_model": 16, "n_layers": 1, "n_heads": 2,
                   "image_size": 12, "cnn_channels": [4]},
        "train": {"dataset": str(reach_root), "steps": 4, "batch_size": 8, "val_fraction": 0.0,
                  "checkpoint_every": 0, "log_every": 1, "progress": False},
    }))
    losses = {}
    for cache in (True, False):
        out = tmp_path / f"run-{cache}"
        assert main(["fit", str(recipe), "--out", str(out), "--set", f"train.cache={str(cache).lower()}"]) == 0
        losses[cache] = json.loads((out / "summary.json").read_text())["final_loss"]
    assert losses[True] == losses[False]


def test_cache_stays_within_its_bound(camera_root):
    """Bug caught: a cache that grows past ``cache_mb`` (memory growing with the frames read),
    miscounts what it holds, or a dataset object that carries the images to every worker."""
    import pickle

    import pyarrow.parquet as pq

    meta = open_metadata(camera_root)
    files = sorted(camera_root.glob("data/*/*.parquet"))
    slots = [  # the encoded images of both cameras in one row group (one episode here)
        pq.ParquetFile(f).read_row_group(g, columns=meta.image_keys).nbytes
        for f in files
        for g in range(pq.ParquetFile(f).num_row_groups)
    ]
    assert len(slots) == 5
    ds = StreamedDataset(meta, list(range(meta.total_episodes)), {"action": [0, 1]}, cache_mb=2.5 * max(slots) / 2**20)
    assert not ds._cache and all(k not in ds.columns for k in meta.image_keys)
    assert len(pickle.dumps(ds)) < sum(slots) / 4
    g = torch.Generator().manual_seed(0)
    for i in torch.randperm(len(ds), generator=g).tolist():
        ds[i]
        assert ds._cached <= ds.cache_bytes
        assert ds._cached == sum(_held(v) for v in ds._cache.values())
    assert 2 <= len(ds._cache) < len(slots)  # in use, and evicting
    uncached = StreamedDataset(meta, [0], {}, cache_mb=0)
    uncached[0]
    assert not uncached._cache and uncached._cached == 0


def _held(images: dict) -> int:
    return sum(a.nbytes for a in images.values())


def test_decoded_frames_stay_within_their_bound(camera_root):
    """Bug caught: kept decoded frames that grow past ``decoded_mb`` or miscount what they hold, frames kept that
    are another row's (checked against an uncached read), or kept frames carried to DataLoader workers."""
    import pickle

    meta = open_metadata(camera_root)
    reference = StreamedDataset(meta, list(range(meta.total_episodes)), {}, cache_mb=0)
    frame_bytes = sum(reference._frame_images(0)[k].nbytes for k in meta.image_keys)
    ds = StreamedDataset(meta, list(range(meta.total_episodes)), {}, cache_mb=0, decoded_mb=10.5 * frame_bytes / 2**20)
    g = torch.Generator().manual_seed(0)
    for i in torch.randperm(len(ds), generator=g)[:40].tolist():
        a, b = ds[i], reference[i]
        for k in meta.image_keys:
            assert torch.equal(a[k], b[k]), (i, k)
        assert ds._decoded_held == frame_bytes * len(ds._decoded) <= ds.decoded_bytes
    assert len(ds._decoded) == 10  # full, and nothing past the bound
    kept = ds._decoded.items()
    assert all(torch.equal(im[k], reference._frame_images(r)[k]) for r, im in kept for k in meta.image_keys)
    worker = pickle.loads(pickle.dumps(ds))
    assert not worker._decoded and worker._decoded_held == 0


def test_auto_streams_image_datasets_only(reach_root):
    """Bug caught: the default ``train.cache: auto`` caching an image dataset in memory (memory that grows with the
    frames), streaming one that has only numeric columns, or streaming videos, which streaming cannot read."""
    from types import SimpleNamespace

    from barrierflow.training.fit import cache_in_memory

    meta = open_metadata(reach_root)
    assert meta.image_keys and not meta.video_keys
    assert cache_in_memory("auto", meta) is False
    assert cache_in_memory(True, meta) is True and cache_in_memory(False, meta) is False
    assert cache_in_memory("auto", SimpleNamespace(image_keys=[], video_keys=[])) is True
    assert cache_in_memory("auto", SimpleNamespace(image_keys=["cam"], video_keys=["cam"])) is True
