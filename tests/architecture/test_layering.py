"""The package's layering, checked on the source: the core never imports the plugins, training
never imports the policies, the shared LeRobot base never imports a policy type's folder, and a
built wheel carries the recipes."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CORE = ROOT / "framework"


def _imports(path: Path, core: Path = CORE) -> set[str]:
    """Every module ``path`` (a file under ``core``) imports, top level or inside functions;
    relative imports resolved."""
    package = ".".join(["barrierflow", *path.relative_to(core).parts[:-1]])
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, base]) if base else ".".join(parts)
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
    return found


def _offenders(folder: Path, forbidden: str) -> list[str]:
    return sorted(
        f"{path.relative_to(ROOT)} imports {name}"
        for path in folder.rglob("*.py")
        for name in _imports(path)
        if name == forbidden or name.startswith(forbidden + ".")
    )


def test_checker_sees_imports_inside_functions(tmp_path):
    """The check must fail on the defect it guards against: a lazy import inside a function body
    (as evaluation/rollout.py had), absolute or relative, counts as much as a top-level one."""
    sample = tmp_path / "framework" / "evaluation" / "x.py"
    sample.parent.mkdir(parents=True)
    sample.write_text("def f():\n    from barrierflow.plugins import CBFFM\n    from ..plugins import qp\n")
    found = _imports(sample, tmp_path / "framework")
    assert {"barrierflow.plugins.CBFFM", "barrierflow.plugins.qp"} <= found


def test_core_never_imports_plugins():
    """Bug caught: evaluation/rollout.py and evaluation/maze.py imported barrierflow.plugins; the
    core reaches plugins only by registered name (barrierflow.registry.load_plugin)."""
    assert _offenders(CORE, "barrierflow.plugins") == []


def test_training_never_imports_policies():
    """Bug caught: training/lerobot_data.py imported barrierflow.policies.lerobot to build a module;
    the policy registry (barrierflow.config.policy) builds it now."""
    assert _offenders(CORE / "training", "barrierflow.policies") == []


def test_the_lerobot_base_never_imports_a_policy_type():
    """The base the LeRobot types share (policies/lerobot/) reaches a type's folder only through the
    registry (its config's ``adapter``), so a new LeRobot type is one folder and one entry point."""
    policies = CORE / "policies"
    types = [d.name for d in policies.iterdir() if (d / "__init__.py").is_file() and d.name != "lerobot"]
    assert "smolvla" in types
    assert [o for name in types for o in _offenders(policies / "lerobot", f"barrierflow.policies.{name}")] == []


@pytest.mark.slow
def test_wheel_ships_the_recipes(tmp_path):
    """Bug caught: recipes lived only in the checkout, so ``load_recipe("so101_pick_place")`` failed
    from an installed wheel. Build the wheel, then load every recipe from it, far from the checkout."""
    source, wheel_dir = tmp_path / "source", tmp_path / "wheel"  # a copy: the build leaves nothing in the checkout
    skip = shutil.ignore_patterns("__pycache__", "*.egg-info")
    for name in ("framework", "plugins", "recipes"):
        shutil.copytree(ROOT / name, source / name, ignore=skip)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, source / name)
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", str(source),
         "-w", str(wheel_dir)],
        check=True, capture_output=True, timeout=300,
    )
    (wheel,) = wheel_dir.glob("barrierflow-*.whl")
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as zf:
        names = set(zf.namelist())
        zf.extractall(site)
    shipped = sorted(p.stem for p in (ROOT / "recipes").glob("*.yaml"))
    assert {f"barrierflow/recipes/{name}.yaml" for name in shipped} <= names
    code = (
        "import barrierflow, sys; from barrierflow.config import load_recipe; "
        f"assert barrierflow.__file__.startswith({str(site)!r}), barrierflow.__file__; "
        f"print([load_recipe(n).name for n in {shipped!r}])"
    )
    run = subprocess.run(
        [sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120,
        env={"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin"},
    )
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == str(shipped)
