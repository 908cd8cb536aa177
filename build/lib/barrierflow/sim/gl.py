"""Headless OpenGL for MuJoCo's renderer: pick a backend and fail with an actionable message."""

from __future__ import annotations

import os

_HINT = (
    "MuJoCo could not create an offscreen OpenGL context (MUJOCO_GL={gl!r}: {err}). "
    "On a headless CPU machine set MUJOCO_GL=egl (needs the Mesa EGL libraries, Debian/Ubuntu: "
    "apt-get install libegl1 libgl1-mesa-dri) or MUJOCO_GL=osmesa (apt-get install libosmesa6); "
    "or collect without images (--set env.cameras=[])."
)


def default_backend() -> str:
    """Use ``MUJOCO_GL=egl`` unless the user chose a backend; returns the backend in use.

    MuJoCo picks its GL backend when it is first imported: call this before ``import mujoco``.
    """
    return os.environ.setdefault("MUJOCO_GL", "egl")


def check_renderer(model, height: int = 16, width: int = 16) -> None:
    """Create and render one tiny frame; raise ``ValueError`` naming what to install on failure."""
    import mujoco

    try:
        renderer = mujoco.Renderer(model, height, width)
        try:
            data = mujoco.MjData(model)
            mujoco.mj_forward(model, data)
            renderer.update_scene(data)
            renderer.render()
        finally:
            renderer.close()
    except Exception as err:  # the backends raise several unrelated types
        raise ValueError(_HINT.format(gl=os.environ.get("MUJOCO_GL"), err=err)) from err
