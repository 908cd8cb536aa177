"""Time per plan of the maze recipe's CBF-FM over FM's, the two interleaved plan by plan in one process
(`barrierflow eval` runs the modes one after another, so its ratio carries the machine's drift); also in
thread CPU time (``ratio_cpu``), which the other jobs on a shared machine disturb less than the wall clock.

    python scripts/bench_maze.py --episodes 100 --set policy.num_steps=16 [--order random] [--json]

``--order random`` runs each trial's two plans in a random order (seeded), so that a plan follows one of its own
mode about half the time: ``ratio_cpu_same`` is CBF-FM's thread CPU time after a CBF-FM plan over FM's after an FM
plan. A plan right after the other mode's runs 2-4 % slower (caches), which biases the alternating ratio.

Same seeds, planner, inpainting and metrics as ``barrierflow eval recipes/maze2d.yaml``; also reports
both methods' mean curvature and acceleration, CBF-FM's cuts per plan and its unmet steps (``cbf_unmet_steps``).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch


def main(argv: list[str] | None = None) -> dict:
    from barrierflow.config import Recipe, from_dict, load_recipe, to_dict
    from barrierflow.config.base import apply_overrides
    from barrierflow.config.policy import policy_type
    from barrierflow.evaluation.maze import MazeSettings, build_barriers, mode_callbacks, plan_metrics
    from barrierflow.flow import Sampler
    from barrierflow.flow.inpaint import Inpaint
    from barrierflow.kinematics import PointKinematics

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", default="recipes/maze2d.yaml")
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--order", choices=("alternate", "random"), default="alternate",
                        help="the two plans of a trial: FM then CBF-FM, or in a random order (see ratio_cpu_same)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    torch.set_grad_enabled(False)
    recipe = from_dict(Recipe, apply_overrides(to_dict(load_recipe(args.recipe)), args.overrides))
    settings = MazeSettings.from_recipe(recipe.eval)
    policy = policy_type(recipe.policy.type).load(recipe.policy, settings.checkpoint)
    barriers, kin = build_barriers(recipe), PointKinematics(2)
    H = policy.chunk_shape[0]
    samplers = {mode: Sampler(policy, recipe.policy.num_steps, kinematics=kin,
                              callbacks=[Inpaint([0, H - 1]), *mode_callbacks(mode, recipe, barriers, kin),
                                         Inpaint([0, H - 1])])
                for mode in ("none", "cbf_fm")}
    condition = policy.condition({"start": torch.as_tensor(settings.start)[None],
                                  "goal": torch.as_tensor(settings.goal)[None]})
    seconds = {mode: [] for mode in samplers}
    cpu = {mode: [] for mode in samplers}
    stats = {"safe": 0, "trap": 0, "cuts": 0.0, "unmet": 0}
    shape = {mode: {"curvature": [], "accel": []} for mode in samplers}
    order, previous, after_same = np.random.default_rng(args.seed), None, {mode: [] for mode in samplers}
    for trial in range(args.seed, args.seed + args.episodes):
        modes = list(samplers)
        if args.order == "random" and order.random() < 0.5:
            modes.reverse()
        for mode in modes:
            sampler = samplers[mode]
            z0 = torch.randn(1, *policy.chunk_shape, generator=torch.Generator().manual_seed(trial))
            z0[:, [0, -1]] = condition["pinned"]
            t0, c0 = time.perf_counter(), time.thread_time()
            z, trace = sampler.sample(z0=z0, condition=condition)
            seconds[mode].append(time.perf_counter() - t0)
            cpu[mode].append(time.thread_time() - c0)
            if mode == previous:
                after_same[mode].append(cpu[mode][-1])
            previous = mode
            plan = policy.action_space.to_physical(z.double())[0].numpy()
            m = plan_metrics(plan, z[0].double().numpy(), barriers, settings.trap_jump, settings.accel_dt)
            shape[mode]["curvature"].append(m["curvature"])
            shape[mode]["accel"].append(m["accel"])
            if mode == "cbf_fm":
                stats["safe"] += min(m["bs"]) >= 0
                stats["trap"] += m["trap"]
                stats["cuts"] += float(np.nansum(trace.stack("cbf_cuts").numpy()))
                stats["unmet"] += int(trace.summary["cbf_unmet_steps"].sum())
    fm, cbf = (np.array(seconds[mode]) for mode in ("none", "cbf_fm"))
    out = {"episodes": args.episodes, "steps": recipe.policy.num_steps, "fm_ms": 1e3 * fm.mean(),
           "cbf_fm_ms": 1e3 * cbf.mean(), "ratio": cbf.mean() / fm.mean(), "ratio_median": float(np.median(cbf / fm)),
           "ratio_cpu": float(np.sum(cpu["cbf_fm"]) / np.sum(cpu["none"])),
           "ratio_cpu_same": float(np.mean(after_same["cbf_fm"]) / np.mean(after_same["none"]))
           if all(after_same.values()) else None,
           "safe_trials": stats["safe"], "trap_trials": stats["trap"], "cuts_per_plan": stats["cuts"] / args.episodes,
           "unmet_steps": stats["unmet"],
           **{f"{key}_{mode}": float(np.mean(values)) for mode, keys in shape.items() for key, values in keys.items()}}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"FM {out['fm_ms']:.1f} ms, CBF-FM {out['cbf_fm_ms']:.1f} ms per plan: {out['ratio']:.3f}× "
              f"(median of per-plan ratios {out['ratio_median']:.3f}, thread CPU time {out['ratio_cpu']:.3f}"
              + (f", after a plan of the same mode {out['ratio_cpu_same']:.3f}" if out["ratio_cpu_same"] else "")
              + "); "
              f"CBF-FM safe {stats['safe']}/{args.episodes}, "
              f"trapped {stats['trap']}, {out['cuts_per_plan']:.1f} cuts per plan, {stats['unmet']} unmet steps; "
              f"curvature FM {out['curvature_none']:.1f}, CBF-FM {out['curvature_cbf_fm']:.1f}; "
              f"accel FM {out['accel_none']:.1f}, CBF-FM {out['accel_cbf_fm']:.2f}")
    return out


if __name__ == "__main__":
    main()
