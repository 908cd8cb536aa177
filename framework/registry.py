"""Plugin registry: safety plugins are found through the ``barrierflow.plugins`` entry points.

A user's package adds a barrier without touching barrierflow by declaring, in its
``pyproject.toml``::

    [project.entry-points."barrierflow.plugins"]
    my_barrier = "my_package.barriers:MyBarrier"
"""

from __future__ import annotations

import inspect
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


def build_plugin(spec: dict[str, Any], where: str = "") -> Any:
    """Instantiate a plugin from a recipe spec such as ``{"type": "wall", "normal": [...]}``; ``where`` is the
    spec's place in the recipe (``safety.barriers[1]``), named by the errors."""
    label = f"{where} " if where else ""
    if "type" not in spec:
        raise ValueError(f"{label}plugin spec {spec!r}: needs a 'type' key naming a registered plugin")
    label += f"(plugin {spec['type']!r})" if where else f"plugin {spec['type']!r}"
    params = {k: v for k, v in spec.items() if k != "type"}
    try:
        factory = load_plugin(spec["type"])
    except ValueError as err:
        raise ValueError(f"{where}: {err}" if where else str(err)) from None
    problem = _parameter_problem(factory, params)
    if problem:
        raise ValueError(f"{label}: {problem}")
    try:
        return factory(**params)
    except TypeError as err:
        raise ValueError(f"{label}: bad parameters {sorted(params)}: {err}") from err


def _parameters(factory: Any) -> list[inspect.Parameter] | None:
    """The keyword parameters of ``factory`` (a class: its ``__init__``); None when any keyword goes (``**kw``)
    or there is no signature to read."""
    try:
        signature = inspect.signature(factory)
    except (TypeError, ValueError):
        return None
    if any(p.kind is p.VAR_KEYWORD for p in signature.parameters.values()):
        return None
    return [p for p in signature.parameters.values() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]


def _parameter_problem(factory: Any, params: dict[str, Any]) -> str | None:
    """What is wrong with calling ``factory(**params)``: the unknown keys and the missing required parameters by
    name, then every parameter it accepts (None when the names fit, or the signature cannot tell)."""
    accepted = _parameters(factory)
    if accepted is None:
        return None
    unknown = sorted(set(params) - {p.name for p in accepted})
    missing = [p.name for p in accepted if p.default is p.empty and p.name not in params]
    problems = [f"unknown parameter{'s' * (len(unknown) > 1)} {', '.join(map(repr, unknown))}"] if unknown else []
    if missing:
        problems.append(f"missing required parameter{'s' * (len(missing) > 1)} {', '.join(map(repr, missing))}")
    if not problems:
        return None
    listed = ", ".join(p.name if p.default is p.empty else f"{p.name}={p.default!r}" for p in accepted)
    return "; ".join(problems) + f"; accepted parameters: {listed or 'none'}"
