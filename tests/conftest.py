"""Suite-wide setup: headless MuJoCo rendering and offline Hugging Face before any import, property tests that
draw the same examples every run, the suite's temp files kept under pytest's own folder, and a third-party
distribution's entry points installed for one test."""

import os
import tempfile
from pathlib import Path

import pytest
from hypothesis import settings

# A gate must not pass or fail by the draw: the same examples every run (``HYPOTHESIS_PROFILE=explore`` draws new
# ones to hunt for cases; pin what it finds with ``@example``).
settings.register_profile("deterministic", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "deterministic"))

# MuJoCo picks its GL backend at first import, which any test module may trigger.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")


@pytest.fixture(scope="session", autouse=True)
def suite_temp_folder(tmp_path_factory):
    """Temp files of the suite and its subprocesses under pytest's folder (which keeps the last runs only): the
    libraries the tests drive through their own API (LeRobot's config parser) leave theirs behind."""
    folder = str(tmp_path_factory.mktemp("tempfile"))
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(tempfile, "tempdir", folder)
        patch.setenv("TMPDIR", folder)
        yield folder


@pytest.fixture
def install_entry_points(tmp_path, monkeypatch):
    """Install, for one test, a distribution declaring ``barrierflow.policies`` entry points
    (``{name: "module:attribute"}``), as a third-party package's pyproject.toml would; returns
    its site folder, where the test may write the modules they name."""

    def install(entries: dict[str, str]) -> Path:
        site = tmp_path / "site"
        info = site / "third_party_policies-0.1.dist-info"
        info.mkdir(parents=True)
        (info / "METADATA").write_text("Metadata-Version: 2.1\nName: third-party-policies\nVersion: 0.1\n")
        lines = "".join(f"{name} = {target}\n" for name, target in entries.items())
        (info / "entry_points.txt").write_text(f"[barrierflow.policies]\n{lines}")
        monkeypatch.syspath_prepend(str(site))
        return site

    return install
