"""The evaluation samples under ``torch.inference_mode`` (as LeRobot's own rollout does): the kinematics,
action space and barrier caches it fills must stay usable under autograd afterwards."""

import mujoco
import numpy as np
import torch

from barrierflow.config import load_recipe
from barrierflow.flow import ActionSpace, Sampler
from barrierflow.sim.robots import get_robot


def test_caches_filled_in_inference_mode_serve_autograd_later():
    recipe = load_recipe("qarm_table_cleanup")
    robot = get_robot(recipe.env.robot)
    kin = robot.kinematics()
    cb = recipe.safety.build(kin)
    H, n = recipe.policy.chunk_size, kin.dof
    space = ActionSpace(torch.full((n,), 0.5), torch.full((n,), 0.1))
    target = torch.zeros(1, H, n)

    def flow(z, tau, condition):
        return (target - z) / (1 - tau.view(-1, 1, 1)).clamp_min(1e-3)

    with torch.inference_mode():  # the first use of every cache (float32 and float64)
        chunk, _ = Sampler(flow, 5, callbacks=[cb], kinematics=kin, action_space=space).sample(
            z0=torch.randn(1, H, n, generator=torch.Generator().manual_seed(0)),
            robot_state=torch.full((1, n), 0.1, dtype=torch.float64))
    assert chunk.is_inference()

    # afterwards, under autograd: ∂p/∂z through the action space and the chain, against MuJoCo's mj_jacSite
    z = torch.tensor([[0.3, -0.2, 0.4, 0.1, 0.0]], dtype=torch.float64)[:, :n].requires_grad_()
    q = space.to_physical(z)
    p = kin.position(q[:, None])[0, 0]
    rows = [torch.autograd.grad(p[i], z, retain_graph=True)[0][0] for i in range(3)]
    jac = torch.stack(rows).numpy()  # (3, n): ∂p/∂z = ∂p/∂q · 0.5

    model = mujoco.MjModel.from_xml_path(str(robot.mjcf))
    data = mujoco.MjData(model)
    ids = [model.joint(j).id for j in robot.joints]
    data.qpos[[model.jnt_qposadr[j] for j in ids]] = q.detach()[0, : len(ids)].numpy()  # QArm units: radians
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    jacp = np.zeros((3, model.nv))
    mujoco.mj_jacSite(model, data, jacp, None, model.site(robot.tool_site).id)
    expected = np.zeros((3, n))
    expected[:, : len(ids)] = jacp[:, [model.jnt_dofadr[j] for j in ids]] * 0.5  # the gripper moves no frame
    np.testing.assert_allclose(jac, expected, atol=1e-6)
