"""Pictures of an evaluation: rates with their Wilson intervals, h and the tracking error over
time per mode, and side-by-side videos of chosen episodes (one panel per mode)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from barrierflow.evaluation.rollout import EpisodeResult
from barrierflow.evaluation.runner import frames_path

SAFE, UNSAFE = (40, 170, 60), (220, 30, 30)
UNSAFE_MPL = tuple(c / 255 for c in UNSAFE)  # the videos' unsafe red, as matplotlib's colour


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_rates(rows: list[dict[str, Any]], path: Path, title: str) -> None:
    """Safety and success per mode as bars with their Wilson 95 % intervals; the legend sits above the bars."""
    plt = _pyplot()
    from matplotlib.lines import Line2D

    fig, ax = plt.subplots(figsize=(1.6 * len(rows) + 2.5, 3.4), layout="constrained")
    width = 0.38
    for offset, key in ((-width / 2, "safety"), (width / 2, "success")):
        x = np.arange(len(rows)) + offset
        ax.bar(x, [100 * r[key] for r in rows], width, label=key)
        lo, hi = (np.array([100 * r[f"{key}_ci"][i] for r in rows]) for i in (0, 1))
        ax.vlines(x, lo, hi, color="black", lw=1)
        ax.plot(np.r_[x, x], np.r_[lo, hi], "_", color="black", ms=8)
    ax.set_xticks(range(len(rows)), [f"{r['mode']}\n(n={r['episodes']})" for r in rows])
    ax.set_ylim(0, 105)
    ax.set_ylabel("% of episodes")
    whisker = Line2D([], [], color="black", lw=1, marker="_", ms=8, label="Wilson 95 % interval")
    handles = [*ax.get_legend_handles_labels()[0], whisker]
    fig.legend(handles=handles, loc="outside upper center", ncols=3, fontsize=8, frameon=False)
    ax.set_title(f"{title}: closed-loop evaluation", fontsize=10)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_traces(
    results: list[EpisodeResult], path: Path, fps: float, highlight: tuple[int, ...] = (), h_unit: str | None = None
) -> None:
    """Per mode (columns): the simulator's h over the episode (top; a line per episode, coloured by seed alike in
    every column, the ``highlight`` seeds drawn bold; h < 0 shaded, each violating episode's minimum marked) and
    the tool-frame tracking error in mm (bottom). ``h_unit`` labels the h axis (None: no unit)."""
    plt = _pyplot()
    modes = list(dict.fromkeys(r.mode for r in results))
    seeds = sorted({r.seed for r in results})
    palette = [c for i, c in enumerate(plt.colormaps["tab10"].colors) if i != 3]  # tab10 without its red: unsafe's
    color = {seed: palette[i % len(palette)] for i, seed in enumerate(seeds)}
    fig, axes = plt.subplots(2, len(modes), figsize=(3.6 * len(modes), 5.2), sharey="row", squeeze=False,
                             layout="constrained")
    for col, mode in enumerate(modes):
        top, bottom = axes[0, col], axes[1, col]
        episodes = [r for r in results if r.mode == mode]
        for r in episodes:
            bold = r.seed in highlight
            style = {"color": color[r.seed], "lw": 1.6 if bold else 0.7, "alpha": 1.0 if bold else 0.5}
            top.plot(np.arange(len(r.h)) / fps, r.h, **style, label=f"seed {r.seed}" if bold else None)
            bottom.plot(np.arange(1, len(r.tracking_error) + 1) / fps, 1e3 * np.asarray(r.tracking_error), **style)
            if r.min_h < 0:
                lowest = int(np.argmin(r.h))
                top.plot(lowest / fps, r.h[lowest], "v", color=UNSAFE_MPL, ms=6, mec="black", mew=0.5)
        top.axhline(0.0, color=UNSAFE_MPL, ls="--", lw=1)
        violations = sum(r.min_h < 0 for r in episodes)
        top.set_title(f"{mode}: {violations}/{len(episodes)} episodes with h < 0", fontsize=10)
        bottom.set_xlabel("time (s)")
    low, high = axes[0, 0].get_ylim()
    low = min(low, -0.08 * (high - low))  # the unsafe band stays visible when every h is positive
    for top in axes[0]:
        top.axhspan(low, 0.0, color=UNSAFE_MPL, alpha=0.12, lw=0)
    axes[0, 0].set_ylim(low, high)
    unit = f" ({h_unit})" if h_unit else ""
    axes[0, 0].set_ylabel(f"simulator's min h{unit}")
    axes[1, 0].set_ylabel("tracking error (mm, tool)")
    if highlight:  # the bold seeds, named once below the columns
        handles, labels = axes[0, 0].get_legend_handles_labels()
        fig.legend(handles, labels, loc="outside lower center", ncols=len(handles), fontsize=8, frameon=False)
    fig.suptitle("each line is one episode (seed), coloured alike in every column\n"
                 "shaded: h < 0 (unsafe); ▼: an episode's lowest h below 0", fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _annotate(frame: np.ndarray, text: str, color: tuple[int, int, int], border: bool) -> np.ndarray:
    from PIL import Image, ImageDraw

    img = Image.fromarray(frame)
    draw = ImageDraw.Draw(img)
    draw.rectangle([0, 0, img.width, 15], fill=(0, 0, 0))
    draw.text((4, 2), text, fill=color)
    if border:
        draw.rectangle([0, 0, img.width - 1, img.height - 1], outline=UNSAFE, width=4)
    return np.asarray(img)


def side_by_side_video(
    frames_dir: Path, seed: int, episodes: list[EpisodeResult], path: Path, fps: float
) -> Path:
    """One video of ``seed`` with a panel per mode in ``episodes`` order (the scene draws the
    keep-out zone; each panel's caption shows the mode, time and h, red while h < 0). Writes
    H.264 mp4 with PyAV, or a GIF when ``path`` ends in ``.gif``. Returns ``path``."""
    panels = []
    for e in episodes:
        with np.load(frames_path(frames_dir, e.mode, seed)) as data:
            panels.append(data["frames"])
    length = max(len(p) for p in panels)
    composed = []
    for t in range(length):
        row = []
        for e, frames in zip(episodes, panels, strict=True):
            i = min(t, len(frames) - 1)
            h = e.h[min(i, len(e.h) - 1)]
            unsafe = h < 0
            end = ("  success" if e.success else "  ended") if t >= len(frames) - 1 else ""
            text = f"{e.mode}  t={i / fps:4.1f}s  h={h:+.4f}{end}"
            row.append(_annotate(frames[i], text, UNSAFE if unsafe else SAFE, unsafe))
        composed.append(np.concatenate(row, axis=1))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    if path.suffix == ".gif":
        _write_gif(composed, tmp, fps)
    else:
        _write_mp4(composed, tmp, fps)
    tmp.replace(path)
    return path


def _write_mp4(frames: list[np.ndarray], path: Path, fps: float) -> None:
    import av

    with av.open(str(path), mode="w") as container:
        stream = container.add_stream("libx264", rate=round(fps))
        stream.height, stream.width = frames[0].shape[:2]
        stream.pix_fmt = "yuv420p"
        for frame in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)


def _write_gif(frames: list[np.ndarray], path: Path, fps: float) -> None:
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
