"""Headless rendering for the sim tests: EGL unless the user chose a backend."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
