"""Entry-point plugin discovery, including a separately installed package."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from barrierflow.cli.main import main
from barrierflow.registry import build_plugin

OURS = {"wall", "sphere", "smoothing", "velocity_box", "cbf_fm", "e2e_cbf"}


def test_our_plugins_are_listed(capsys):
    assert main(["plugins", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert {r["name"] for r in rows} >= OURS
    assert all(set(r) == {"name", "kind", "module", "description"} for r in rows)
    kinds = {r["name"]: r["kind"] for r in rows}
    assert kinds["wall"] == "barrier" and kinds["cbf_fm"] == "callback"


def test_build_plugin_from_a_recipe_spec():
    """Each spec builds the registered class with every field passed through: the built plugins behave exactly like
    directly constructed ones (fails if a key is dropped, renamed or defaulted on the way)."""
    import torch

    from barrierflow.kinematics import PointKinematics
    from barrierflow.plugins import Smoothing, SphereBarrier, VelocityBox, WallBarrier

    kin = PointKinematics(3)
    q = torch.randn(4, 6, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    pairs = [
        ({"type": "wall", "normal": [0.0, 0.0, 1.0], "offset": 0.05}, WallBarrier([0.0, 0.0, 1.0], 0.05)),
        ({"type": "sphere", "center": [0.1, 0.2, 0.3], "radius": 0.4}, SphereBarrier([0.1, 0.2, 0.3], 0.4)),
    ]
    for spec, direct in pairs:
        built = build_plugin(spec)
        assert type(built) is type(direct)
        for a, b in zip(built.evaluate(q, kin), direct.evaluate(q, kin), strict=True):
            torch.testing.assert_close(a, b, rtol=0, atol=0)
    spec = {"type": "velocity_box", "vmin": [-1.0, -2.0], "vmax": [1.0, 2.0], "dt": 0.1, "from_state": True}
    assert build_plugin(spec) == VelocityBox([-1.0, -2.0], [1.0, 2.0], 0.1, from_state=True)
    smoothing = {"type": "smoothing", "weight": 3.0, "dt": 0.1, "of": "chunk"}
    assert build_plugin(smoothing) == Smoothing(3.0, 0.1, of="chunk")


def _safety_error(**safety) -> str:
    """The message of the ValueError building the ``safety`` section raises."""
    from barrierflow.config import from_dict
    from barrierflow.config.safety import SafetyConfig
    from barrierflow.kinematics import PointKinematics

    config = from_dict(SafetyConfig, safety, "safety")
    with pytest.raises(ValueError) as err:
        config.build(PointKinematics(3))
    return str(err.value)


def test_bad_plugin_parameters_name_the_spec_and_the_parameters():
    """Bug caught: ``[{type: smoothing}]`` said ``bad parameters []: Smoothing.__init__() missing 2 required
    positional arguments`` and a wall with an unknown ``colour`` listed all its four keys as bad, neither naming
    where in the recipe the spec is nor what the plugin accepts; a sphere without a radius raised KeyError."""
    sphere = {"type": "sphere", "center": [0.0, 0.0, 0.0], "radius": 0.1}
    text = _safety_error(barriers=[sphere], terms=[{"type": "smoothing"}])
    assert text == ("safety.terms[0] (plugin 'smoothing'): missing required parameters 'weight', 'dt'; "
                    "accepted parameters: weight, dt, of='correction', anchor=True")
    wall = {"type": "wall", "normal": [0.0, 0.0, 1.0], "offset": 0.0, "colour": "red"}
    text = _safety_error(barriers=[sphere, wall])
    assert text == ("safety.barriers[1] (plugin 'wall'): unknown parameter 'colour'; "
                    "accepted parameters: normal, offset=0.0, frame=None")
    text = _safety_error(barriers=[{"type": "sphere", "center": [0.0, 0.0, 0.0], "size": 1}], inflate=0.02)
    assert text.startswith("safety.barriers[0] (plugin 'sphere'): unknown parameter 'size'; "
                           "missing required parameter 'radius'; accepted parameters: center, radius, frame=None")
    assert _safety_error(barriers=[{"type": "nope"}]).startswith("safety.barriers[0]: plugin 'nope': not registered")


def test_a_third_party_package_adds_a_barrier(tmp_path):
    pkg = tmp_path / "src"
    (pkg / "ring_barrier").mkdir(parents=True)
    (pkg / "ring_barrier" / "__init__.py").write_text(textwrap.dedent('''
        """A third-party barrier."""
        import torch
        from barrierflow.plugins import Barrier

        class RingBarrier(Barrier):
            """Stay within ``radius`` of the origin: h = r² − ‖p‖²."""
            def __init__(self, radius, frame=None):
                super().__init__(frame)
                self.radius = radius
            def h_task(self, p):
                return self.radius**2 - (p * p).sum(-1), -2 * p
    '''))
    (pkg / "pyproject.toml").write_text(textwrap.dedent('''
        [build-system]
        requires = ["setuptools"]
        build-backend = "setuptools.build_meta"
        [project]
        name = "ring-barrier"
        version = "0.1"
        [project.entry-points."barrierflow.plugins"]
        ring = "ring_barrier:RingBarrier"
    '''))
    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
         "--target", str(target), str(pkg)],
        check=True,
    )
    script = textwrap.dedent('''
        import json, torch
        from barrierflow.registry import available_plugins, build_plugin
        from barrierflow.flow import Sampler
        from barrierflow.kinematics import PointKinematics
        from barrierflow.plugins import CBFFM
        names = [p.name for p in available_plugins()]
        ring = build_plugin({"type": "ring", "radius": 1.0})
        flow = lambda z, t, c: torch.full_like(z, 2.0)
        cb = CBFFM(ring, PointKinematics(2), alpha=5.0, kappa=50.0, tau_s=0.0, condition="discrete")
        z, _ = Sampler(flow, 10, callbacks=[cb]).sample(z0=torch.zeros(4, 5, 2, dtype=torch.float64))
        from barrierflow.config import load_recipe
        from barrierflow.sim.barriers import measure
        from barrierflow.sim.collect import make_env
        recipe = load_recipe("qarm_table_cleanup", ["safety.barriers=[{type: ring, radius: 0.6, frame: tool}]"])
        env = make_env(recipe)
        env.reset(seed=0)
        base = env.unwrapped
        measured = list(measure(base.barriers, base.model, base.data).values())
        tool = 0.36 - float((base.data.site("tool").xpos ** 2).sum())  # MuJoCo's own site position
        print(json.dumps({"names": names, "max_norm": float(z.norm(dim=-1).max()), "sim": measured, "tool": tool}))
    ''')
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(target), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert "ring" in result["names"] and set(result["names"]) >= OURS
    assert result["max_norm"] < 1.05  # unfiltered: 2√2; concave h leaves a small cutting-plane residual
    assert not Path(target / "barrierflow").exists()  # barrierflow itself untouched
    assert result["sim"] == [pytest.approx(result["tool"], abs=1e-12)]  # the simulator measures it on MuJoCo's site
