"""Suite-wide setup: headless MuJoCo rendering and offline Hugging Face before any import."""

import os

# MuJoCo picks its GL backend at first import, which any test module may trigger.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
