"""A recipe's safety section on the real SO-101 model, checked with MuJoCo's own site positions."""

import dataclasses

import mujoco
import numpy as np
import pytest
import torch

from barrierflow.config import load_recipe
from barrierflow.flow import Sampler
from barrierflow.plugins import CBFFM
from barrierflow.sim.robots import get_robot


def mujoco_tool(robot):
    """q (degrees, arm joints first) → the tool site's position by MuJoCo's own kinematics."""
    model = mujoco.MjModel.from_xml_path(str(robot.mjcf))
    data = mujoco.MjData(model)
    site = model.site(robot.tool_site).id
    joint_adr = [model.joint(j).qposadr[0] for j in robot.joints]

    def position(q_deg):
        data.qpos[:] = 0
        data.qpos[joint_adr] = np.deg2rad(q_deg[: len(joint_adr)])
        mujoco.mj_kinematics(model, data)
        return data.site_xpos[site].copy()

    return position


def test_so101_recipe_keeps_the_gripper_out_of_the_zone():
    recipe = load_recipe("so101_pick_place")
    robot = get_robot("so101")
    kin = robot.kinematics()
    assert recipe.safety.condition == "discrete"
    # filtering from τ = 0: the noise starts around the (safe) robot state, the flow pulls it in;
    # the recipe's smoothing is kept, its velocity box is tested on its own elsewhere
    terms = [t for t in recipe.safety.terms if t["type"] != "velocity_box"]
    safety = dataclasses.replace(recipe.safety, tau_s=0.0, terms=terms).build(kin)
    assert isinstance(safety, CBFFM) and safety.smoothing is not None
    sphere = recipe.safety.barriers[0]
    centre, radius = np.array(sphere["center"]), sphere["radius"]

    # a configuration whose tool point sits inside the zone (random search in joint space)
    gen = torch.Generator().manual_seed(0)
    candidates = (torch.rand(20000, 1, 6, generator=gen, dtype=torch.float64) - 0.5) * 180
    dist = (kin.position(candidates)[:, 0] - torch.tensor(centre)).norm(dim=-1)
    inside = candidates[dist.argmin(), 0]
    assert float(dist.min()) < 0.5 * radius
    H = 10
    target = inside.expand(H, 6)

    def concentrated(z, tau, c):
        return (target - z) / (1 - tau.view(-1, 1, 1)).clamp_min(1e-3)

    # the robot starts a few centimetres outside the zone, close to the target
    near = ((dist > radius + 0.03) & (dist < radius + 0.06)).nonzero()[:, 0]
    start = candidates[near[(candidates[near, 0] - inside).norm(dim=-1).argmin()], 0]
    z0 = start + torch.randn(8, H, 6, generator=gen, dtype=torch.float64) * 5.0
    state = start.expand(8, 6).clone()
    chunk, trace = Sampler(concentrated, 10, callbacks=[safety]).sample(z0=z0, robot_state=state)

    tool = mujoco_tool(robot)

    def mujoco_h(q_deg):
        return float(((tool(q_deg) - centre) ** 2).sum() - radius**2)

    assert mujoco_h(target[0].numpy()) < 0  # the unfiltered chunk ends inside the zone
    assert (trace.summary["cbf_relaxed_steps"] == 0).all()
    for b in range(chunk.shape[0]):
        hs = [mujoco_h(chunk[b, i].numpy()) for i in range(H)]
        assert min(hs) >= -1e-9, (b, min(hs))


def test_inflate_enlarges_the_filter_barriers_only():
    from barrierflow.config.safety import SafetyConfig
    from barrierflow.kinematics import PointKinematics

    cfg = SafetyConfig(
        inflate=0.02,
        barriers=[
            {"type": "sphere", "center": [0.0, 0.0, 0.0], "radius": 0.1},
            {"type": "wall", "normal": [0.0, 0.0, 1.0], "offset": 0.05},
        ],
    )
    cb = cfg.build(PointKinematics(3))
    sphere, wall = cb.barriers
    assert sphere.radius == pytest.approx(0.12) and float(wall.offset) == pytest.approx(0.07)
    assert cfg.barriers[0]["radius"] == 0.1  # the recipe (and the simulator's measurement) keep the truth


# the optional from-state speed limit in the recipe's comment (degrees/s, gripper unbounded)
SO101_BOX = {"type": "velocity_box", "vmin": [-250.0] * 5 + [-3000.0], "vmax": [250.0] * 5 + [3000.0],
             "dt": 0.0333333, "from_state": True}


def test_so101_recipe_certifies_risky_chunks_with_a_from_state_box():
    """Expert-like chunks from a safe state into the zone, a concentrated flow, the recipe's whole
    safety plus its optional from-state velocity box (discrete, correction smoothing, inflate): every chunk ends
    certified, checked with MuJoCo's site positions, and within the box. Before unit-free rows,
    every cut was flagged relaxed (h in m², joints in degrees) and 6 of 6 chunks ended unsafe."""
    recipe = load_recipe("so101_pick_place")
    robot = get_robot("so101")
    kin = robot.kinematics()
    sphere = recipe.safety.barriers[0]
    centre, radius = torch.tensor(sphere["center"], dtype=torch.float64), sphere["radius"] + recipe.safety.inflate
    tool = mujoco_tool(robot)

    def mujoco_dist(q_deg):
        return float(np.linalg.norm(tool(q_deg) - centre.numpy()))

    gen = torch.Generator().manual_seed(0)
    cand = (torch.rand(20000, 1, 6, generator=gen, dtype=torch.float64) - 0.5) * 180
    dist = (kin.position(cand)[:, 0] - centre).norm(dim=-1)
    H = recipe.policy.chunk_size
    box = SO101_BOX
    safety = dataclasses.replace(recipe.safety, terms=[*recipe.safety.terms, box])
    vmax = torch.tensor(box["vmax"], dtype=torch.float64) * box["dt"]
    for ii in (dist < 0.6 * radius).nonzero()[:, 0][:4]:
        inside = cand[ii, 0]
        near = ((dist > radius + 0.01) & (dist < radius + 0.04)).nonzero()[:, 0]
        start = cand[near[(cand[near, 0] - inside).norm(dim=-1).argmin()], 0]
        target = start + torch.linspace(0, 1, H, dtype=torch.float64)[:, None] * (inside - start)

        def flow(z, tau, c, target=target):
            return (target - z) / (1 - tau.view(-1, 1, 1)).clamp_min(1e-3)

        z0 = start + torch.randn(1, H, 6, generator=gen, dtype=torch.float64) * 5.0
        chunk, trace = Sampler(flow, recipe.policy.num_steps, callbacks=[safety.build(kin)]).sample(
            z0=z0, robot_state=start[None].clone())
        assert mujoco_dist(target[-1].numpy()) < radius  # unfiltered, the chunk ends in the zone
        assert float(trace.summary["min_h_end"]) >= 0
        assert min(mujoco_dist(q.numpy()) for q in chunk[0]) >= sphere["radius"]
        steps = torch.diff(torch.cat([start[None], chunk[0]]), dim=0).abs()
        assert (steps <= vmax + 1e-6).all()


def test_so101_recipe_corrections_ramp_up_from_the_robot_state():
    """The shipped recipe's safety (no box) on expert-like chunks that dive into the zone from a safe
    state: the corrected chunk is safe by MuJoCo and one the servos can follow — no tool step, the
    first one from the robot included, exceeds 2.5× the unfiltered chunk's largest (measured ≤ 2.3×).
    Without the correction smoothing's anchor at the state the detour shifted the whole chunk: first
    steps of 42–335 mm where the policy asked for 8–15 mm (ratios 5–24×), the cause of 220 mm
    tracking errors in closed loop."""
    recipe = load_recipe("so101_pick_place")
    robot = get_robot("so101")
    kin = robot.kinematics()
    assert not any(t["type"] == "velocity_box" for t in recipe.safety.terms)
    sphere = recipe.safety.barriers[0]
    centre, radius = torch.tensor(sphere["center"], dtype=torch.float64), sphere["radius"] + recipe.safety.inflate
    tool = mujoco_tool(robot)
    gen = torch.Generator().manual_seed(0)
    cand = (torch.rand(20000, 1, 6, generator=gen, dtype=torch.float64) - 0.5) * 180
    dist = (kin.position(cand)[:, 0] - centre).norm(dim=-1)
    H = recipe.policy.chunk_size
    for ii in (dist < 0.6 * radius).nonzero()[:, 0][:6]:
        inside = cand[ii, 0]
        near = ((dist > radius + 0.01) & (dist < radius + 0.04)).nonzero()[:, 0]
        start = cand[near[(cand[near, 0] - inside).norm(dim=-1).argmin()], 0]
        target = start + torch.linspace(0, 1, H + 1, dtype=torch.float64)[1:, None] * (inside - start)

        def flow(z, tau, c, target=target):
            return (target - z) / (1 - tau.view(-1, 1, 1)).clamp_min(1e-3)

        z0 = start + torch.randn(1, H, 6, generator=gen, dtype=torch.float64) * 5.0
        chunk, trace = Sampler(flow, recipe.policy.num_steps, callbacks=[recipe.safety.build(kin)]).sample(
            z0=z0, robot_state=start[None].clone())
        assert float(trace.summary["min_h_end"]) >= 0
        assert min(float(np.linalg.norm(tool(q.numpy()) - centre.numpy())) for q in chunk[0]) >= sphere["radius"]

        def tool_steps(c, start=start):
            path = np.stack([tool(q.numpy()) for q in torch.cat([start[None], c])])
            return np.linalg.norm(np.diff(path, axis=0), axis=1)

        free, safe = tool_steps(target), tool_steps(chunk[0])
        assert safe[0] <= 2.5 * free.max(), (safe[0], free.max())
        assert safe.max() <= 2.5 * free.max(), (safe.max(), free.max())
