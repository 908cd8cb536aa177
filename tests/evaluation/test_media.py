"""The evaluation's pictures on hand-made episodes: the rate bars and the h traces with their violations marked."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from png_checks import ink, read_png

from barrierflow.evaluation.media import plot_rates, plot_traces
from barrierflow.evaluation.rollout import EpisodeResult
from barrierflow.sim.barriers import SimBarrier, h_unit


def episode(mode: str, seed: int, h: list[float]) -> EpisodeResult:
    return EpisodeResult(seed=seed, mode=mode, scenario="delayed", success=True, min_h=min(h), steps=len(h) - 1,
                         chunks=1, h=h, tracking_error=[0.001] * (len(h) - 1), max_joint_tracking_error=0.0,
                         actions_sha256="")


def red_pixels_below_zero(panel: np.ndarray) -> int:
    """Red pixels under a top panel's dashed zero line (the row with the most red): the violation markers (the
    shaded band is too pale to count as red ink)."""
    r, g, b = panel[..., 0], panel[..., 1], panel[..., 2]
    red = (r - np.maximum(g, b)) > 0.25
    zero = int(red.sum(1).argmax())
    return int(red[zero + 3 :].sum())


def test_traces_mark_each_violation_in_red(tmp_path: Path) -> None:
    """One seed under two modes: the episode whose h dips below 0 gets a red marker under the zero line, the safe
    one none, and the seed's line is the same blue in both columns (fails when a violation goes unmarked, or the
    band below 0 is drawn in the marker's red)."""
    t = np.linspace(0, 1, 60)
    dipping = list(0.05 + 0.08 * np.cos(2 * np.pi * t))
    safe = list(0.05 + 0.04 * np.cos(2 * np.pi * t))
    path = tmp_path / "traces.png"
    plot_traces([episode("none", 1000, dipping), episode("cbf_fm", 1000, safe)], path, fps=30.0, h_unit="m")
    rgb = read_png(path, (792, 572))
    top = rgb[: rgb.shape[0] // 2]
    left, right = top[:, : top.shape[1] // 2], top[:, top.shape[1] // 2 :]
    assert ink(left, "blue") > 1e-3 and ink(right, "blue") > 1e-3
    assert red_pixels_below_zero(left) > 20 and red_pixels_below_zero(right) == 0


def test_rates_plot_keeps_its_size_with_the_legend_outside(tmp_path: Path) -> None:
    """One bar group per mode at (1.6 · modes + 2.5) × 3.4 in, 120 dpi, whatever the legend and title need."""
    row = {"mode": "cbf_fm", "episodes": 4, "safety": 1.0, "safety_ci": (0.51, 1.0), "success": 0.75,
           "success_ci": (0.3, 0.95)}
    plot_rates([row], tmp_path / "eval.png", "qarm_table_cleanup")
    rgb = read_png(tmp_path / "eval.png", (492, 408))
    assert ink(rgb, "blue") > 1e-2  # the safety bar


def test_h_unit_is_the_barriers_common_unit() -> None:
    """A sphere's h is a squared distance (m²), a wall's a distance (m); a mix has no single unit."""
    sphere = SimBarrier("zone", "sphere", "tool", center=np.zeros(3), radius=0.1)
    wall = SimBarrier("wall", "wall", "tool", normal=np.array([1.0, 0.0, 0.0]), offset=0.2)
    assert h_unit([sphere]) == "m²" and h_unit([wall, wall]) == "m" and h_unit([sphere, wall]) is None
    ring = SimBarrier("ring_0", "ring", "tool", task_h=lambda p: 0.0)  # a plugin's: its unit is unknown here
    assert h_unit([ring]) is None and h_unit([wall, ring]) is None
