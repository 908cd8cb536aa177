"""Typed, validated configs and recipes."""

from barrierflow.config.base import ConfigError, from_dict, to_dict
from barrierflow.config.recipe import Recipe, load_recipe

__all__ = ["ConfigError", "Recipe", "from_dict", "load_recipe", "to_dict"]
