"""The arm checkpoints shipped in ``checkpoints/`` load against their recipes and run (a fresh
clone evaluates ``recipes/<name>.yaml`` without collecting or training)."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

from barrierflow.cli.main import main

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", ["so101_pick_place", "qarm_table_cleanup"])
def test_recipe_evaluates_its_shipped_checkpoint(name: str, tmp_path: Path) -> None:
    folder = ROOT / "checkpoints" / name
    files = [f for f in folder.rglob("*") if f.is_file()]
    assert (folder / "config.json").is_file() and (folder / "README.md").is_file()
    assert sum(f.stat().st_size for f in files) < 8e6, "a shipped checkpoint stays a few MB"
    buf = io.StringIO()
    args = ["eval", str(ROOT / "recipes" / f"{name}.yaml"), "--episodes", "1", "--modes", "none", "cbf_fm",
            "--set", "env.max_episode_steps=10", "--out", str(tmp_path / "eval"), "--no-progress", "--json"]
    with contextlib.redirect_stdout(buf):
        assert main(args) == 0
    rows = json.loads(buf.getvalue().strip().splitlines()[-1])["rows"]
    assert [r["mode"] for r in rows] == ["none", "cbf_fm"]
    results = json.loads((tmp_path / "eval" / "results.json").read_text())
    assert Path(results["checkpoint"]).resolve() == folder.resolve()
