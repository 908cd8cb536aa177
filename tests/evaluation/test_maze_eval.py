"""Maze2D benchmark: the peers' metrics against closed-form truths, the bad-input errors, and
one end-to-end run of every mode through `barrierflow eval` on a tiny checkpoint."""

import json
import math

import numpy as np
import pytest
import torch

from barrierflow.cli.eval_maze import MAZE_MODES as CLI_MODES
from barrierflow.cli.main import main
from barrierflow.config import load_recipe, to_dict
from barrierflow.evaluation.maze import MAZE_MODES, MazeSettings, check_setup, evaluate_maze, plan_metrics
from barrierflow.kinematics import PointKinematics
from barrierflow.plugins.barriers.sphere import SphereBarrier
from barrierflow.policies.planner.module import PlannerModule, load_planner, save_planner

H = 32
TINY = ["policy.chunk_size=32", "policy.num_steps=8", "eval.fast_steps=8"]


def test_metrics_on_a_circle_and_a_line():
    R, n = 0.5, 50
    theta = np.linspace(0, 1.5 * math.pi, n)
    d = theta[1] - theta[0]
    circle = np.stack([R * np.cos(theta), R * np.sin(theta)], -1)
    m = plan_metrics(circle + 3.0, circle, [SphereBarrier([3.0, 3.0], 0.2)], trap_jump=0.2, accel_dt=0.01)
    assert m["curvature"] == pytest.approx(1 / R, rel=1e-9)  # every triple's circumcircle is the circle
    assert m["accel"] == pytest.approx(4 * R * math.sin(d / 2) ** 2 / 0.01**2, rel=1e-9)
    assert m["bs"][0] == pytest.approx(R**2 - 0.2**2)
    assert not m["trap"]
    line = np.stack([np.linspace(-1, 1, 21), np.zeros(21)], -1)
    m = plan_metrics(line, line, [SphereBarrier([0.0, 0.0], 0.3)], trap_jump=0.2, accel_dt=0.01)
    assert m["curvature"] == 0 and m["accel"] == pytest.approx(0, abs=1e-9) and m["bs"][0] == pytest.approx(-0.09)
    jumpy = line.copy()
    jumpy[10:] += [0.0, 0.25]
    assert plan_metrics(jumpy, jumpy, [SphereBarrier([5.0, 5.0], 0.3)], 0.2, 0.01)["trap"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A fit-style run directory of an untrained tiny planner (H = 32, 8 steps)."""
    run = tmp_path_factory.mktemp("maze_run")
    recipe = load_recipe("maze2d", TINY)
    torch.manual_seed(0)
    module = PlannerModule(H, [0.5, 0.5], [7.5, 10.5], channels=[8, 16], fold=4)
    save_planner(module, run, {"validated_steps": [8]})
    (run / "config.json").write_text(json.dumps(to_dict(recipe)))
    return run


def test_bad_setups_fail_before_any_trial(tiny_run):
    recipe = load_recipe("maze2d", TINY)
    policy = load_planner(tiny_run)
    barriers = [SphereBarrier([4.5, 5.3], 1.0)]
    with pytest.raises(ValueError, match="outside the maze"):
        check_setup(MazeSettings(), [SphereBarrier([20.0, 5.0], 1.0)], policy, 8)
    with pytest.raises(ValueError, match="inside obstacle"):
        check_setup(MazeSettings(start=(4.5, 6.0)), barriers, policy, 8)
    with pytest.raises(ValueError, match="not a free point"):
        check_setup(MazeSettings(goal=(2.0, 2.0)), barriers, policy, 8)
    with pytest.raises(ValueError, match="validated with steps"):
        check_setup(MazeSettings(), barriers, policy, 256)
    with pytest.raises(ValueError, match="unknown mode"):
        evaluate_maze(recipe, tiny_run, ["fast"], 1, 0)
    with pytest.raises(ValueError, match="chunk_size"):
        evaluate_maze(load_recipe("maze2d", ["policy.chunk_size=64"]), tiny_run, ["none"], 1, 0)


@pytest.mark.slow
def test_every_mode_end_to_end_through_the_cli(tiny_run, capsys):
    assert tuple(CLI_MODES) == MAZE_MODES
    code = main(["eval", str(tiny_run), "--modes", *MAZE_MODES, "--episodes", "1", "--json", "--no-progress"])
    assert code == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["recipe"] == "maze2d" and out["trials"] == 1
    assert [r["mode"] for r in out["rows"]] == list(MAZE_MODES)
    keys = {"mode", "bs1", "bs2", "safe_trials", "trap_pct", "time_per_plan_s", "time_per_step_ms", "curvature",
            "accel", "success_rate"}
    assert all(set(r) == keys for r in out["rows"])
    rows = {r["mode"]: r for r in out["rows"]}
    # the in-loop methods with hard rows at the end certify the final plan of every trial
    assert rows["cbf_fm"]["safe_trials"] == 1 and rows["safediffuser_ros"]["safe_trials"] == 1
    assert rows["safediffuser_ros"]["bs1"] >= 0.01 - 1e-6
    for name in ("results.json", "plans.png", "report.md"):
        assert (tiny_run / "eval" / name).is_file()
    trials = json.loads((tiny_run / "eval" / "results.json").read_text())["trial_results"]
    none = [t for t in trials if t["mode"] == "none"]
    assert [t["seed"] for t in none] == [1000]


def _cbf_fm_plan(recipe, plan: torch.Tensor, extra=()):
    """The recipe's CBF-FM (16 steps) on a flow concentrated on ``plan`` (384, 2) past the circle at
    (4.5, 5.3), r = 1, start and goal inpainted (``extra`` callbacks after them): the plan, its metrics and
    the sampler's trace."""
    from barrierflow.evaluation.maze import mode_callbacks
    from barrierflow.flow import Sampler
    from barrierflow.flow.inpaint import Inpaint
    from barrierflow.kinematics import PointKinematics

    space = load_planner(MazeSettings().checkpoint).action_space
    circle = SphereBarrier([4.5, 5.3], 1.0)
    kin = PointKinematics(2)
    target = space.from_physical(plan[None]).float()

    def velocity(z, tau, condition):
        return (target - z) / (1 - tau.view(-1, 1, 1))

    pins = Inpaint([0, 383])
    callbacks = [pins, *mode_callbacks("cbf_fm", recipe, [circle], kin), pins, *extra]
    sampler = Sampler(velocity, 16, callbacks=callbacks, kinematics=kin, action_space=space, chunk_shape=(384, 2))
    z0 = torch.randn(1, 384, 2, generator=torch.Generator().manual_seed(0))
    z, trace = sampler.sample(z0=z0, condition={"pinned": target[:, [0, -1]]})
    m = plan_metrics(space.to_physical(z.double())[0].numpy(), z[0].double().numpy(), [circle], 0.2, 0.01)
    return z, target, m, trace


@pytest.mark.parametrize("kappa", [None, 20.0])
@pytest.mark.parametrize("offset", [0.3, 0.09, 0.05])
def test_recipe_cbf_fm_detours_a_plan_through_the_circle_instead_of_tearing_it(offset, kappa):
    """A flow towards a straight plan through the circle, ``offset`` from its centre, pinned at both ends.

    In h = ‖p − c‖² − r² the waypoints of the crossing lie at h ≈ −r² with gradients 2(p − c) that vanish
    towards the centre and point along the plan: a cut linearised there pushed the crossing's waypoints
    apart along the plan and tore it (0.05 from the centre: a jump of 0.74). The recovering chunk's cuts
    linearise the distance form 2r(‖p − c‖ − r), whose gradient has norm 2r and points across the plan:
    with the recipe's chunk smoothing the plan bends around the circle as a whole, at the recipe's κ and at
    the sharper κ = 20 of the recipe before (where the squared-distance cut tore it), and ends certified (at
    the margin with the recipe's κ; κ = 20 spends the cut budget before)."""
    recipe = load_recipe("maze2d", ["policy.num_steps=16", *([f"safety.kappa={kappa}"] if kappa else [])])
    assert recipe.safety.terms, "the maze recipe's CBF-FM smooths the chunk"
    center, along = torch.tensor([4.5, 5.3], dtype=torch.float64), torch.tensor([1.0, 3.0], dtype=torch.float64)
    along = along / along.norm()
    across = torch.stack([-along[1], along[0]])
    ends = torch.stack([center - 3 * along, center + 3 * along]) + offset * across
    line = ends[0] + torch.linspace(0, 1, 384, dtype=torch.float64)[:, None] * (ends[1] - ends[0])
    z, _, m, trace = _cbf_fm_plan(recipe, line)
    assert m["bs"][0] >= (0.0 if kappa else recipe.safety.margin - 1e-6)
    assert bool(trace.summary["cbf_certified"].all())
    jumps = torch.diff(z[0].double(), dim=0).norm(dim=1)
    assert not m["trap"] and float(jumps.max()) < 0.1, float(jumps.max())


@pytest.mark.parametrize("pinned", [False, True])
def test_recipe_cbf_fm_holds_the_inpainted_goal_in_its_qp(pinned):
    """The trap the planner leaves: its free waypoints stop short of the inpainted goal (≈ 1 unit, as the
    shipped planner's do in cell (7, 8)), so the plan jumps onto the goal. The recipe's CBF-FM holds the
    pinned start and goal in its QP (``safety.pinned: [0, -1]``): its chunk smoothing then spreads the gap
    over the last waypoints (no jump > 0.20); without the pins the smoothing also moves the goal, which the
    inpainting then moves back, and the jump stays. The pinned ends are exact either way."""
    import dataclasses

    recipe = load_recipe("maze2d", ["policy.num_steps=16"])
    assert recipe.safety.pinned == [0, -1]
    if not pinned:
        recipe = dataclasses.replace(recipe, safety=dataclasses.replace(recipe.safety, pinned=[]))
    start, short, goal = (torch.tensor(p, dtype=torch.float64) for p in ([3.2, 2.3], [6.5, 8.0], [7.0, 9.0]))
    line = start + torch.linspace(0, 1, 383, dtype=torch.float64)[:, None] * (short - start)  # passes the circle
    z, target, m, trace = _cbf_fm_plan(recipe, torch.cat([line, goal[None]]))
    assert m["bs"][0] >= 0 and bool(trace.summary["cbf_certified"].all())
    assert torch.equal(z[:, [0, -1]], target[:, [0, -1]])
    assert m["trap"] is not pinned


def test_recipe_smoothing_filters_the_plan_alike_at_16_and_256_steps():
    """The recipe's CBF-FM on a flow concentrated on a jittery plan x̂ (a smooth arc plus white jitter, far
    from the obstacles: no barrier row), 16 and 256 steps. Its smoothing acts on the flow's prediction of
    the final plan, so the returned plan is x̂ filtered by (I + 2λDᵀD)⁻¹ with the ends held, at either step
    count: checked against that closed form (a dense solve), and its curvature a fraction of x̂'s at both.
    On the iterate (the paper's λ‖D y‖², of: chunk) the last step filters by (I + 2λΔτ²DᵀD)⁻¹: the weight
    that smooths at 16 steps left the plan as jittery as the flow at 256 (curvature 0.9× x̂'s)."""
    import dataclasses

    from barrierflow.evaluation.maze import mode_callbacks
    from barrierflow.flow import Sampler
    from barrierflow.flow.inpaint import Inpaint
    from barrierflow.kinematics import PointKinematics

    space = load_planner(MazeSettings().checkpoint).action_space
    kin = PointKinematics(2)
    far = {"type": "sphere", "center": [0.9, 9.0], "radius": 0.3}  # never near the arc
    s = torch.linspace(0, 1, 384, dtype=torch.float64)[:, None]
    arc = torch.cat([3.0 + 2.0 * torch.cos(2 * s), 3.0 + 4.0 * torch.sin(2 * s)], 1)
    plan = arc + 0.01 * torch.randn(384, 2, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    target = space.from_physical(plan[None]).float()
    (term,) = load_recipe("maze2d").safety.terms
    lam = term["weight"] / term["dt"] ** 2
    # ½‖y − x̂‖² + λ‖Dy‖² over the free waypoints, the ends held at x̂'s (physical units)
    D = np.diff(np.eye(384), axis=0)
    K = np.eye(384) + 2 * lam * D.T @ D
    x = space.to_physical(target.double())[0].numpy()
    free = np.arange(1, 383)
    expected = x.copy()
    expected[free] = np.linalg.solve(K[np.ix_(free, free)], x[free] - K[np.ix_(free, [0, 383])] @ x[[0, 383]])

    def velocity(z, tau, condition):
        return (target - z) / (1 - tau.view(-1, 1, 1))

    def curvature(p):
        p = space.from_physical(torch.as_tensor(p)[None])[0].numpy()
        return plan_metrics(p, p, [], 1.0, 0.01)["curvature"]

    for steps in (16, 256):
        recipe = load_recipe("maze2d", [f"policy.num_steps={steps}"])
        recipe = dataclasses.replace(recipe, safety=dataclasses.replace(recipe.safety, barriers=[far]))
        pins = Inpaint([0, 383])
        sampler = Sampler(velocity, steps, callbacks=[pins, *mode_callbacks("cbf_fm", recipe, [], kin), pins],
                          kinematics=kin, action_space=space, chunk_shape=(384, 2))
        z0 = torch.randn(1, 384, 2, generator=torch.Generator().manual_seed(0))
        z, _ = sampler.sample(z0=z0, condition={"pinned": target[:, [0, -1]]})
        got = space.to_physical(z.double())[0].numpy()
        np.testing.assert_allclose(got, expected, atol=1e-4)
        assert curvature(got) < 0.3 * curvature(x), (steps, curvature(got), curvature(x))


def test_recipe_cbf_fm_holds_a_recovering_plans_prediction_at_the_margin():
    """With the recipe's Smoothing(of="prediction") a recovering chunk is held where its QP acts: the flow's
    prediction of the final plan after the step, P = z_k + (1 − τ_k)/Δτ · (z_{k+1} − z_k), has every waypoint at
    the margin of both obstacles at every recovering step (recomputed here from the sampler's iterates and the
    barriers' values), and at the last step P is the returned plan itself. The flow goes straight through the
    circle: the iterates are inside it at τ_s."""
    from barrierflow.flow import SamplerCallback
    from barrierflow.registry import build_plugin

    class Iterates(SamplerCallback):
        def __init__(self):
            self.z = []

        def on_step_end(self, ctx):
            self.z.append((ctx.tau, ctx.z.double(), ctx.z_next.double()))

    recipe = load_recipe("maze2d", ["policy.num_steps=16"])
    ends = torch.tensor([[3.4, 2.3], [5.4, 8.3]], dtype=torch.float64)
    line = ends[0] + torch.linspace(0, 1, 384, dtype=torch.float64)[:, None] * (ends[1] - ends[0])
    record = Iterates()
    _, _, _, trace = _cbf_fm_plan(recipe, line, [record])
    space = load_planner(MazeSettings().checkpoint).action_space
    kin = PointKinematics(2)
    barriers = [build_plugin(spec) for spec in recipe.safety.barriers]
    recovering = [k for k, step in enumerate(trace.steps) if bool(step.get("cbf_recovering", torch.zeros(1)).any())]
    assert recovering and recovering[-1] == 15
    for k in recovering:
        tau, z, z_next = record.z[k]
        q, q_next = space.to_physical(z), space.to_physical(z_next)
        ahead = q + (1 - tau) * 16 * (q_next - q)
        worst = min(float(bar.value(ahead, kin).min()) for bar in barriers)
        assert worst >= recipe.safety.margin - 1e-4, (k, worst)
        if k == recovering[0]:
            assert min(float(bar.value(q, kin).min()) for bar in barriers) < 0
    assert bool(trace.summary["cbf_certified"].all())


def test_the_recipe_finds_its_shipped_planner_from_any_directory(tmp_path, monkeypatch, capsys):
    """`barrierflow eval path/to/recipes/maze2d.yaml` run outside the project evaluates the planner shipped next
    to the recipe (its relative `eval.checkpoint` is looked up in the recipe's project, as the arm recipes'
    checkpoints are), instead of failing on `checkpoints/maze2d` relative to the current directory."""
    from barrierflow.config.recipe import recipe_path

    recipe = recipe_path("maze2d").resolve()
    monkeypatch.chdir(tmp_path)
    code = main(["eval", str(recipe), "--modes", "none", "--episodes", "1", "--set", "policy.num_steps=16",
                 "--out", str(tmp_path / "out"), "--json", "--no-progress"])
    assert code == 0
    assert json.loads(capsys.readouterr().out)["trials"] == 1
    assert (tmp_path / "out" / "results.json").is_file()


def test_interleaved_trials_give_each_mode_the_plans_it_gives_alone(tiny_run):
    """Modes run trial by trial in rotated order (fair timing); a mode's plans must not depend on its company."""
    from barrierflow.evaluation.maze import interleaved_order

    modes = ["none", "cbf_fm", "safeflowmatcher"]
    orders = [interleaved_order(modes, k) for k in range(3)]
    assert all(sorted(o) == sorted(modes) for o in orders)
    assert [o[0] for o in orders] == modes  # each mode leads once in len(modes) trials
    recipe = load_recipe("maze2d", TINY)
    together = evaluate_maze(recipe, tiny_run, modes, 3, 5, progress=False)["trial_results"]
    alone = evaluate_maze(recipe, tiny_run, ["cbf_fm"], 3, 5, progress=False)["trial_results"]
    mine = [t for t in together if t.mode == "cbf_fm"]
    assert [t.seed for t in mine] == [5, 6, 7] == [t.seed for t in alone]
    for a, b in zip(mine, alone, strict=True):
        np.testing.assert_array_equal(a.plan, b.plan)
