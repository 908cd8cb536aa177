"""A recipe's safety section on the real SO-101 model, checked with MuJoCo's own site positions."""

import dataclasses

import mujoco
import numpy as np
import pytest
import torch

from barrierflow.config import load_recipe
from barrierflow.flow import Sampler, SamplerCallback, StepContext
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


class _Iterates(SamplerCallback):
    """Records the sampler's iterates z_τ (physical units: no action space)."""

    def __init__(self) -> None:
        self.z: list[torch.Tensor] = []

    def on_velocity(self, ctx: StepContext) -> None:
        self.z.append(ctx.z.clone())


def test_so101_box_bounds_the_returned_chunk_not_the_noisy_iterates():
    """The recipe's safety with its optional from-state box, a flow whose chunk depends on the iterate (the exact
    flow of Gaussian data N(m, s²) from N(m, σ²) noise: E[x | z_τ] = m + τs²(z_τ − τm − (1 − τ)m)/(τ²s² + (1 − τ)²σ²)),
    a slow chunk m far from the zone and inside the box: CBF-FM returns exactly the unfiltered chunk, although every
    iterate before the last step breaks the box (noise, not motion). Boxing those iterates clipped the noise
    toward the state and changed the chunk (in closed loop: chunks that held the arm at its home pose)."""
    recipe = load_recipe("so101_pick_place")
    robot = get_robot("so101")
    kin = robot.kinematics()
    terms = [*recipe.safety.terms, SO101_BOX]
    safety = dataclasses.replace(recipe.safety, terms=terms).build(kin)
    H, s, sigma = recipe.policy.chunk_size, 1.0, 20.0
    state = torch.tensor([90.0, -60.0, 40.0, 60.0, 0.0, 30.0], dtype=torch.float64)  # pan 90°: away from the zone
    m = state + torch.arange(1, H + 1, dtype=torch.float64)[:, None] * torch.tensor([1.0, 1.0, -1.0, 1.0, 2.0, 0.0])

    def gaussian_flow(z, tau, c):
        t = tau.view(-1, 1, 1).to(z)
        posterior = m + t * s**2 * (z - m) / (t**2 * s**2 + (1 - t) ** 2 * sigma**2)
        return (posterior - z) / (1 - t)

    gen = torch.Generator().manual_seed(3)
    z0 = m + sigma * torch.randn(4, H, 6, generator=gen, dtype=torch.float64)
    seen = _Iterates()
    plain, _ = Sampler(gaussian_flow, recipe.policy.num_steps, callbacks=[seen]).sample(z0=z0)
    filtered, trace = Sampler(gaussian_flow, recipe.policy.num_steps, callbacks=[safety]).sample(
        z0=z0, robot_state=state.expand(4, 6).clone())
    step = torch.tensor(SO101_BOX["vmax"], dtype=torch.float64) * SO101_BOX["dt"]

    def in_box(c):
        return (torch.diff(torch.cat([state.expand(c.shape[0], 1, 6), c], 1), dim=1).abs() <= step + 1e-9).all()

    assert in_box(plain)  # the unfiltered chunk is a slow motion inside the box ...
    assert all(not in_box(z[i:i + 1]) for z in seen.z[1:] for i in range(4))  # ... its noisy iterates are not
    assert float(CBFFM.chunk_h(safety, plain, kin).min()) > 0.05  # far outside the (inflated) zone
    assert torch.allclose(filtered, plain, atol=1e-9, rtol=0)
    assert bool(trace.summary["cbf_certified"].all())
