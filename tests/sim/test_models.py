"""The MJCF models: ChainKinematics (the analytic serial-chain path) agrees with MuJoCo's own kinematics."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from barrierflow.kinematics import ChainKinematics
from barrierflow.sim.robots import ASSETS, QARM, SO101

CASES = [
    (SO101, SO101.mjcf, None),
    (QARM, QARM.mjcf, None),
    (SO101, ASSETS / "so101" / "scene_pick_place.xml", "base"),
    (QARM, ASSETS / "qarm" / "scene_table_cleanup.xml", "base"),
]


@pytest.mark.parametrize(("robot", "path", "root"), CASES, ids=lambda c: getattr(c, "name", c))
def test_chain_matches_mujoco(robot, path, root) -> None:
    model = mujoco.MjModel.from_xml_path(str(path))
    data = mujoco.MjData(model)
    kin = ChainKinematics.from_mjcf(
        path, robot.tool_site, joints=[*robot.joints, None], units="rad", root_body=root
    )
    rng = np.random.default_rng(0)
    ids = [model.joint(j).id for j in robot.joints]
    lo, hi = model.jnt_range[ids, 0], model.jnt_range[ids, 1]
    qs = rng.uniform(lo, hi, size=(16, len(ids)))
    q_t = torch.tensor(np.concatenate([qs, np.zeros((16, 1))], 1), dtype=torch.float64)
    pos, jac = kin.position_and_jacobian(q_t)
    jacp = np.zeros((3, model.nv))
    site = model.site(robot.tool_site).id
    base = model.body(robot.base_body)
    for i, q in enumerate(qs):
        data.qpos[[model.jnt_qposadr[j] for j in ids]] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacSite(model, data, jacp, None, site)
        # the chain is rooted at the base body (at the world origin in both scenes)
        assert np.allclose(data.xpos[base.id], 0.0)
        np.testing.assert_allclose(pos[i].numpy(), data.site_xpos[site], atol=1e-6)
        dofs = [model.jnt_dofadr[j] for j in ids]
        np.testing.assert_allclose(jac[i, :, :-1].numpy(), jacp[:, dofs], atol=1e-6)
        np.testing.assert_allclose(jac[i, :, -1].numpy(), 0.0, atol=0)


# Published parameters, copied from /work/shared/reference/robots.md (whose sources the asset READMEs name:
# MuJoCo Menagerie trs_so_arm100 for the SO-101, Quanser's DH table for the QArm).
#: SO-101 body poses (pos, wxyz quat) base → shoulder → upper_arm → lower_arm → wrist → gripper; each joint a
#: hinge about local z at pos 0; then the ``gripperframe`` site offset in the gripper body.
SO101_BODIES = [
    ((0.0388353, 0.0, 0.0624), (0.0, 0.0, -1.0, 0.0)),
    ((-0.0303992, -0.0182778, -0.0542), (0.5, -0.5, -0.5, -0.5)),
    ((-0.11257, -0.028, 0.0), (0.707107, 0.0, 0.0, 0.707107)),
    ((-0.1349, 0.0052, 0.0), (0.707107, 0.0, 0.0, -0.707107)),
    ((0.0, -0.0611, 0.0181), (0.0172091, -0.0172091, 0.706897, 0.706897)),
]
SO101_SITE = (-0.0079, -0.000218121, -0.0981274)
#: QArm standard DH lengths L1..L5 (m)
QARM_L = (0.14, 0.35, 0.05, 0.25, 0.15)


def _quat_matrix(w: float, x: float, y: float, z: float) -> np.ndarray:
    w, x, y, z = np.array([w, x, y, z]) / np.linalg.norm([w, x, y, z])
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def so101_tool(q: np.ndarray) -> np.ndarray:
    """Tool point from the published body table: compose pos, quat, then the joint's rotation about z."""
    rot, pos = np.eye(3), np.zeros(3)
    for (offset, quat), angle in zip(SO101_BODIES, q, strict=True):
        c, s = np.cos(angle), np.sin(angle)
        pos = pos + rot @ np.array(offset)
        rot = rot @ _quat_matrix(*quat) @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return pos + rot @ np.array(SO101_SITE)


def qarm_tool(phi: np.ndarray) -> np.ndarray:
    """Tool tip from Quanser's standard DH table (a, α, d, θ)."""
    l1, l2, l3, l4, l5 = QARM_L
    beta = np.arctan(l3 / l2)

    def dh(a: float, alpha: float, d: float, theta: float) -> np.ndarray:
        ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
        return np.array(
            [[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1]]
        )

    t = (dh(0, -np.pi / 2, l1, phi[0]) @ dh(np.hypot(l2, l3), 0, 0, phi[1] + beta - np.pi / 2)
         @ dh(0, -np.pi / 2, 0, phi[2] - beta) @ dh(0, 0, l4 + l5, phi[3]))
    return t[:3, 3]


@pytest.mark.parametrize(("robot", "published", "home"), [(SO101, so101_tool, [0.391, 0.0, 0.226]),
                                                         (QARM, qarm_tool, [0.45, 0.0, 0.49])], ids=["so101", "qarm"])
def test_published_tool_points(robot, published, home) -> None:
    """Our MJCF's tool site, as MuJoCo computes it, equals the forward kinematics of the published parameters
    (robots.md: SO-101 body table, QArm DH) at q = 0 and at random joint angles, and q = 0 is the published
    home point (fails for a wrong body offset, axis, site, sign or joint order in the model file)."""
    model = mujoco.MjModel.from_xml_path(str(robot.mjcf))
    data = mujoco.MjData(model)
    adr = [model.joint(j).qposadr[0] for j in robot.joints]
    rng = np.random.default_rng(0)
    for q in [np.zeros(len(adr)), *rng.uniform(-1.2, 1.2, (8, len(adr)))]:
        data.qpos[:] = 0
        data.qpos[adr] = q
        mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(data.site(robot.tool_site).xpos, published(q), atol=2e-6)
    np.testing.assert_allclose(published(np.zeros(len(adr))), home, atol=1.5e-3)


def test_degree_units_chain_rule() -> None:
    """SO-101 in LeRobot's degrees: positions equal MuJoCo's site, and the Jacobian equals a central finite
    difference of MuJoCo's site position over steps of 1e-4° (fails if the π/180 chain rule is
    missing, inverted or applied to the gripper)."""
    joints = [*SO101.joints, None]
    deg = ChainKinematics.from_mjcf(SO101.mjcf, "gripperframe", joints=joints, units="deg")
    model = mujoco.MjModel.from_xml_path(str(SO101.mjcf))
    data = mujoco.MjData(model)
    adr = [model.joint(j).qposadr[0] for j in SO101.joints]

    def site(q_deg: np.ndarray) -> np.ndarray:
        data.qpos[:] = 0
        data.qpos[adr] = np.deg2rad(q_deg[:5])
        mujoco.mj_kinematics(model, data)
        return data.site("gripperframe").xpos.copy()

    for q in ([10.0, -20.0, 30.0, 40.0, -50.0, 50.0], [-35.0, 15.0, -60.0, 5.0, 90.0, 10.0]):
        q = np.array(q)
        p_d, j_d = deg.position_and_jacobian(torch.tensor(q[None], dtype=torch.float64))
        np.testing.assert_allclose(p_d[0].numpy(), site(q), atol=1e-9)
        step = 1e-4
        fd = np.stack([(site(q + step * e) - site(q - step * e)) / (2 * step) for e in np.eye(6)], 1)
        np.testing.assert_allclose(j_d[0].numpy(), fd, atol=1e-8)
        assert np.abs(j_d[0, :, 5].numpy()).max() == 0.0  # the gripper moves no tool point
