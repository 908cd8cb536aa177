"""ChainKinematics against MuJoCo's own kinematics and Jacobians."""

from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from barrierflow.kinematics import ChainKinematics, PointKinematics
from barrierflow.kinematics._pk_compat import upstream_joint_type_bug_present

MODEL = Path(__file__).with_name("arm2.xml")


@pytest.mark.parametrize("units", ["rad", "deg"])
def test_positions_and_jacobians_match_mujoco(units):
    # action order differs from the chain, with a gripper-like dimension that moves nothing
    kin = ChainKinematics.from_mjcf(MODEL, "tool", joints=["j2", None, "j1", "j3"], units=units)
    model = mujoco.MjModel.from_xml_path(str(MODEL))
    data = mujoco.MjData(model)
    site = model.site("tool").id
    scale = 180 / np.pi if units == "deg" else 1.0
    q = torch.randn(3, 5, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * scale
    p, jac = kin.position_and_jacobian(q)
    assert p.shape == (3, 5, 3) and jac.shape == (3, 5, 3, 4)
    for b in range(3):
        for i in range(5):
            qpos = q[b, i, [2, 0, 3]].numpy() / scale  # model order j1, j2, j3
            data.qpos[:] = qpos
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            jp = np.zeros((3, model.nv))
            mujoco.mj_jacSite(model, data, jp, None, site)
            assert np.abs(p[b, i].numpy() - data.site_xpos[site]).max() < 1e-6
            ours = jac[b, i].numpy()[:, [2, 0, 3]] * scale
            assert np.abs(ours - jp).max() < 1e-6
            assert np.abs(jac[b, i, :, 1].numpy()).max() == 0.0


def test_clear_errors():
    with pytest.raises(ValueError, match="frame='nope'"):
        ChainKinematics.from_mjcf(MODEL, "nope")
    with pytest.raises(ValueError, match="units"):
        ChainKinematics.from_mjcf(MODEL, "tool", units="grad")
    with pytest.raises(ValueError, match="no action dimension drives"):
        ChainKinematics.from_mjcf(MODEL, "tool", joints=["j1", "j2"])
    with pytest.raises(ValueError, match="path"):
        ChainKinematics.from_mjcf(MODEL.with_name("missing.xml"), "tool")
    with pytest.raises(ValueError, match="last dimension"):
        PointKinematics(2).position(torch.zeros(3, 3))


SLIDE_AND_HINGE = """<mujoco><worldbody><body name="cart" pos="0.1 0 0.2">
  <joint name="rail" type="slide" axis="1 0 0"/><geom type="box" size="0.02 0.02 0.02"/>
  <body name="arm" pos="0 0 0.1"><joint name="hinge" axis="0 1 0"/><geom type="box" size="0.02 0.02 0.02"/>
    <site name="tip" pos="0.2 0 0"/></body></body></worldbody></mujoco>"""


def test_upstream_joint_type_workaround_still_needed(tmp_path, monkeypatch):
    """pytorch-kinematics' own joint-type map cannot parse a MuJoCo model (KeyError on MuJoCo's integer joint
    type); with barrierflow's workaround the slide + hinge chain matches MuJoCo's site positions. Fails when
    upstream fixes its map (then delete barrierflow/kinematics/_pk_compat.py), or if the workaround maps the
    joint types wrongly (a slide parsed as a hinge moves the tip along an arc, not the rail)."""
    from pytorch_kinematics import mjcf as pk_mjcf

    from barrierflow.kinematics import _pk_compat
    from barrierflow.kinematics.reference import PytorchKinematicsChain

    path = tmp_path / "slide_hinge.xml"
    path.write_text(SLIDE_AND_HINGE)
    assert upstream_joint_type_bug_present()
    with monkeypatch.context() as m:
        m.setattr(pk_mjcf, "JOINT_TYPE_MAP", dict(_pk_compat._ORIGINAL))  # upstream, unpatched
        with pytest.raises(KeyError):
            PytorchKinematicsChain.from_mjcf(path, "tip")
    kin = PytorchKinematicsChain.from_mjcf(path, "tip", joints=["rail", "hinge"])
    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)
    q = torch.tensor([[0.0, 0.0], [0.3, 0.0], [-0.2, 0.7], [0.15, -1.2]], dtype=torch.float64)
    positions = kin.position(q)
    for qi, p in zip(q, positions, strict=True):
        data.qpos[:] = qi.numpy()
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(p.numpy(), data.site("tip").xpos, atol=1e-9)
