"""Checks that a saved plot is a real figure: its pixel size, and ink where its panels should be."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image


def read_png(path: Path, size: tuple[int, int]) -> np.ndarray:
    """The RGB pixels (H, W, 3) of a PNG of ``size`` (width, height); fails for another size or a blank image."""
    with Image.open(path) as image:
        assert image.format == "PNG" and image.size == size, f"{path}: {image.format} {image.size}, expected {size}"
        rgb = np.asarray(image.convert("RGB"), dtype=np.float64) / 255
    assert (rgb.min(-1) < 0.9).mean() > 0.01, f"{path}: almost blank"
    return rgb


def ink(rgb: np.ndarray, hue: str) -> float:
    """Fraction of pixels clearly ``"blue"`` (b − r > 0.25) or ``"red"`` (r − max(g, b) > 0.25), blends included."""
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return float(((b - r) > 0.25).mean() if hue == "blue" else ((r - np.maximum(g, b)) > 0.25).mean())
