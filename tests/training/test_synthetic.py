"""The synthetic SO-101 camera dataset behind ``bench train --frames``."""

from __future__ import annotations

import numpy as np
import pytest

from barrierflow.training.lerobot_data import open_metadata
from barrierflow.training.synthetic import make_camera_dataset


def test_camera_dataset_has_the_recipe_features(camera_root):
    """Bug caught: a dataset `fit` of the SO-101 recipe would reject (robot, shapes), a wrong
    frame or episode count, or images that do not vary (which would compress unrealistically)."""
    meta = open_metadata(camera_root)
    assert meta.robot_type == "so101" and meta.total_frames == 230 and meta.total_episodes == 5
    assert [meta.episodes[e]["length"] for e in range(5)] == [50, 50, 50, 50, 30]
    shapes = {k: tuple(f["shape"]) for k, f in meta.features.items() if f["dtype"] != "int64"}
    assert shapes["observation.state"] == shapes["action"] == (6,)
    assert shapes["observation.environment_state"] == (17,)
    assert meta.image_keys == ["observation.images.front", "observation.images.wrist"]
    assert shapes["observation.images.front"] == (32, 32, 3) and not meta.video_keys

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset(meta.repo_id, root=camera_root)
    a, b, other = (ds[i]["observation.images.front"].numpy() for i in (0, 1, 60))
    assert a.std() > 0.05  # not constant
    assert 0 < np.abs(a - b).mean() < np.abs(a - other).mean()  # smooth in time, new per episode
    assert not np.array_equal(a, ds[0]["observation.images.wrist"].numpy())


@pytest.mark.parametrize(
    ("kwargs", "match"), [({"frames": 0}, "frames=0"), ({"episode_length": 1}, "episode_length=1")]
)
def test_camera_dataset_rejects_bad_sizes(tmp_path, kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_camera_dataset(tmp_path / "ds", **{"frames": 10, **kwargs})
