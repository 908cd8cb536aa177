"""Recipes: YAML files under ``recipes/`` validated into a typed :class:`Recipe`.

Sections: ``env`` (sim scene), ``dataset`` (collection), ``policy`` (typed by its
``type``, see :mod:`barrierflow.config.policy`) and ``train`` (fitting), ``safety`` (the
sampler's safety plugins). Each section's dataclass lives in its own module of this package.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from barrierflow.config.base import ConfigError, apply_overrides, from_dict
from barrierflow.config.env import DatasetConfig, EnvConfig
from barrierflow.config.policy import PolicyConfig, default_policy_config
from barrierflow.config.safety import SafetyConfig
from barrierflow.config.train import TrainConfig


def _recipes_dir() -> Path:
    """``recipes/`` of the checkout, else the copy a wheel ships as package data (``barrierflow/recipes``)."""
    here = Path(__file__).resolve()
    checkout, packaged = here.parents[2] / "recipes", here.parents[1] / "recipes"
    return checkout if checkout.is_dir() else packaged


RECIPES_DIR = _recipes_dir()


@dataclass
class Recipe:
    """A whole recipe. Sections other than ``name`` are optional mappings until their owner
    module types them; unknown top-level keys fail."""

    name: str
    description: str = ""
    env: EnvConfig = field(default_factory=EnvConfig)
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    policy: PolicyConfig = field(default_factory=default_policy_config)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: dict[str, Any] = field(default_factory=dict)
    safety: SafetyConfig = field(default_factory=SafetyConfig)


def recipe_path(name_or_path: str | Path) -> Path:
    """A recipe file: an existing path, or the name of a YAML file in ``recipes/``."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    candidate = RECIPES_DIR / f"{name_or_path}.yaml"
    if candidate.is_file():
        return candidate
    known = sorted(f.stem for f in RECIPES_DIR.glob("*.yaml")) if RECIPES_DIR.is_dir() else []
    raise ConfigError(f"recipe {str(name_or_path)!r}: no such file or recipe; known recipes: {known}")


def load_recipe(name_or_path: str | Path, overrides: list[str] | None = None) -> Recipe:
    """Load and validate a recipe, applying ``key=value`` overrides first.

    Args:
        name_or_path: a YAML file, or the name of a shipped recipe (``so101_pick_place``,
            ``qarm_table_cleanup``, ``maze2d``; from a checkout or an installed wheel).
        overrides: ``key.sub=value`` strings, values parsed as YAML (``--set`` on the command line).

    Returns:
        The typed :class:`Recipe`; its ``policy`` is the config class of ``policy.type``.

    Raises:
        ConfigError: naming the file or the first invalid key.
    """
    path = recipe_path(name_or_path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        raise ConfigError(f"recipe {str(path)!r}: not valid YAML: {_one_line(err)}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"recipe {str(path)!r}: cannot be read ({err})") from None
    if not isinstance(data, dict):
        raise ConfigError(f"recipe {str(path)!r}: expected a mapping at the top level")
    data = apply_overrides(data, overrides or [])
    return from_dict(Recipe, data)


def _one_line(err: Exception) -> str:
    """A YAML parser error on one line (its position included)."""
    return " ".join(str(err).split())
