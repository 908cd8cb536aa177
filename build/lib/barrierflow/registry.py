"""Plugin registry: safety plugins are found through the ``barrierflow.plugins`` entry points.

A user's package adds a barrier without touching barrierflow by declaring, in its
``pyproject.toml``::

    [project.entry-points."barrierflow.plugins"]
    my_barrier = "my_package.barriers:MyBarrier"
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from importlib.metadata import entry_points
from typing import Any

GROUP = "barrierflow.plugins"


@dataclass(frozen=True)
class PluginInfo:
    """One registered plugin: its name, kind (barrier, term, callback, filter), module, summary."""

    name: str
    kind: str
    module: str
    description: str

    def to_dict(self) -> dict[str, str]:
        return asdict(self)


def _entry_points() -> dict[str, Any]:
    return {ep.name: ep for ep in entry_points(group=GROUP)}


def load_plugin(name: str) -> Any:
    """The class or factory registered under ``name``."""
    eps = _entry_points()
    if name not in eps:
        raise ValueError(f"plugin {name!r}: not registered; available: {sorted(eps)}")
    return eps[name].load()


def available_plugins() -> list[PluginInfo]:
    """Every registered plugin, sorted by name (a plugin that fails to import is reported)."""
    infos = []
    for name, ep in sorted(_entry_points().items()):
        try:
            obj = ep.load()
        except Exception as err:  # a broken third-party plugin must not hide the others
            infos.append(PluginInfo(name, "broken", ep.value.split(":")[0], f"failed to import: {err}"))
            continue
        doc = (obj.__doc__ or "").strip().splitlines()
        infos.append(
            PluginInfo(name, getattr(obj, "kind", "unknown"), obj.__module__, doc[0] if doc else "")
        )
    return infos


def build_plugin(spec: dict[str, Any]) -> Any:
    """Instantiate a plugin from a recipe spec such as ``{"type": "wall", "normal": [...]}``."""
    if "type" not in spec:
        raise ValueError(f"plugin spec {spec!r}: needs a 'type' key naming a registered plugin")
    params = {k: v for k, v in spec.items() if k != "type"}
    factory = load_plugin(spec["type"])
    try:
        return factory(**params)
    except TypeError as err:
        raise ValueError(f"plugin {spec['type']!r}: bad parameters {sorted(params)}: {err}") from err
