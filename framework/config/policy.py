"""The ``policy`` section of a recipe and the registry of policy types.

Every policy type registers a :class:`PolicyType`: its config dataclass (a subclass of
:class:`PolicyConfig`), how to build its training module and how to load a trained one as a
:class:`~barrierflow.flow.FlowPolicy` — in the style of LeRobot's
``PreTrainedConfig.register_subclass``. The recipe's ``policy.type`` picks the entry; nothing
else in barrierflow dispatches on the type's name. A policy is one folder under
``barrierflow/policies/`` (``config.py`` declaring the type, the model and module files beside
it) and one entry point in the ``barrierflow.policies`` group, so a third-party package adds a
policy without touching barrierflow::

    [project.entry-points."barrierflow.policies"]
    my_policy = "my_package.config:POLICY"   # a PolicyType

:func:`register_policy` registers one in-process (tests, notebooks). The builders are named by
``"module:attribute"`` strings and imported only when used, so reading a recipe never imports
a model (or LeRobot).
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from barrierflow.config.base import ConfigError, from_dict

if TYPE_CHECKING:
    import torch

    from barrierflow.config.recipe import Recipe
    from barrierflow.flow import FlowPolicy
    from barrierflow.training import PolicyModule

GROUP = "barrierflow.policies"
DEFAULT_TYPE = "native"


@dataclass
class PolicyConfig:
    """Fields every policy type has: ``type`` (the registered name), ``chunk_size`` (H actions a
    chunk), ``n_action_steps`` (executed per chunk; None: the whole chunk), ``num_steps`` (Euler
    steps of the Sampler) and ``normalization`` (action/state map). Subclasses add their own."""

    type: str = DEFAULT_TYPE
    chunk_size: int = 10
    n_action_steps: int | None = None
    num_steps: int = 10
    normalization: Literal["MEAN_STD", "MIN_MAX", "QUANTILES"] = "MEAN_STD"

    @classmethod
    def from_mapping(cls, data: dict[str, Any], path: str = "policy") -> PolicyConfig:
        """The config class registered for ``data["type"]``, built from ``data`` (see
        :func:`policy_config_from_dict`)."""
        return policy_config_from_dict(data, path)

    def validate(self) -> None:
        """Raise a ConfigError naming the first invalid common field."""
        for name in ("chunk_size", "num_steps"):
            if getattr(self, name) < 1:
                raise ConfigError(f"policy.{name}={getattr(self, name)}: must be >= 1")
        if self.n_action_steps is not None and not 1 <= self.n_action_steps <= self.chunk_size:
            raise ConfigError(
                f"policy.n_action_steps={self.n_action_steps}: must be in [1, chunk_size={self.chunk_size}]"
            )


@dataclass(frozen=True)
class PolicyType:
    """One registered policy type.

    ``module`` names ``f(config, dataset_meta) -> PolicyModule`` (a trainable module for a
    LeRobot dataset's metadata, trained by :func:`barrierflow.training.fit.fit_recipe`);
    ``loader`` names ``f(config, checkpoint, pretrained) -> FlowPolicy`` (the sampling policy
    of a ``barrierflow fit`` run directory, or of the saved directory ``pretrained`` for
    policies kept in their own format); ``fit`` optionally names ``f(recipe, out, resume) ->
    summary`` for a policy that trains on its own data instead (the Maze2D planner; its
    ``module`` is then None); ``export`` optionally names ``f(checkpoint) -> {name: tensor}``,
    the tensors the sampling policy needs, which its ``loader`` also reads from a weights-only
    checkpoint (``barrierflow export``; a type without one cannot be exported). Each is a
    ``"module:attribute"`` string, imported when called.
    """

    name: str
    config: type[PolicyConfig]
    module: str | None
    loader: str
    fit: str | None = None
    export: str | None = None

    def build_module(self, config: PolicyConfig, dataset_meta: Any) -> PolicyModule:
        """The trainable PolicyModule of ``config`` for the dataset described by ``dataset_meta``."""
        if self.module is None:
            raise ValueError(f"policy.type={self.name!r} builds no module for a LeRobot dataset; it has its own fit")
        return _resolve(self.module)(config, dataset_meta)

    def load(self, config: PolicyConfig, checkpoint: str | Path, pretrained: str | Path | None = None) -> FlowPolicy:
        """The trained policy of ``checkpoint`` (or ``pretrained``) as a FlowPolicy, in eval mode."""
        return _resolve(self.loader)(config, checkpoint, pretrained)

    def run_fit(self, recipe: Recipe, out: str | Path, resume: bool) -> dict[str, Any]:
        """Train with the type's own ``fit`` (only for types that declare one)."""
        if self.fit is None:
            raise ValueError(f"policy.type={self.name!r} trains through the Trainer (it declares no own fit)")
        return _resolve(self.fit)(recipe, out, resume)

    def sampling_weights(self, checkpoint: str | Path) -> dict[str, torch.Tensor]:
        """The tensors the sampling policy of ``checkpoint`` uses (only for types that declare ``export``)."""
        if self.export is None:
            raise ValueError(f"policy.type={self.name!r} declares no weights-only export")
        return _resolve(self.export)(checkpoint)


_REGISTERED: dict[str, PolicyType] = {}


def register_policy(policy_type: PolicyType) -> PolicyType:
    """Register ``policy_type`` in this process (entry points need no call); returns it."""
    if not issubclass(policy_type.config, PolicyConfig):
        raise TypeError(f"PolicyType {policy_type.name!r}: config must subclass PolicyConfig")
    _REGISTERED[policy_type.name] = policy_type
    return policy_type


def unregister_policy(name: str) -> None:
    """Remove a type registered with :func:`register_policy` (entry points stay)."""
    _REGISTERED.pop(name, None)


def _entry_points() -> dict[str, Any]:
    return {ep.name: ep for ep in entry_points(group=GROUP)}


def policy_types() -> list[str]:
    """Every registered policy type's name, sorted."""
    return sorted(set(_entry_points()) | set(_REGISTERED))


def policy_type(name: str) -> PolicyType:
    """The registered :class:`PolicyType` called ``name``; unknown names list the known ones."""
    if name in _REGISTERED:
        return _REGISTERED[name]
    eps = _entry_points()
    if name not in eps:
        raise ConfigError(f"policy.type: expected one of the registered policy types {policy_types()}, got {name!r}")
    found = eps[name].load()
    if not isinstance(found, PolicyType) or found.name != name:
        raise ConfigError(f"policy.type={name!r}: entry point {eps[name].value!r} is not a PolicyType named {name!r}")
    return found


def default_policy_config() -> PolicyConfig:
    """The config of the default type (``native``) with its defaults."""
    return policy_type(DEFAULT_TYPE).config()


def policy_config_from_dict(data: dict[str, Any], path: str = "policy") -> PolicyConfig:
    """The typed config of ``data["type"]`` (default ``native``), validated.

    Keys of :data:`LEGACY_FLAT_FIELDS` that ``type`` lacks are dropped, so recipes and run
    configs written when one flat config served every type (``--set policy.type=pi0`` on a
    native recipe included) load as before; any other unknown key is an error.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping, got {data!r}")
    name = data.get("type", DEFAULT_TYPE)
    if not isinstance(name, str):
        raise ConfigError(f"{path}.type: expected a string naming a policy type, got {name!r}")
    cls = policy_type(name).config
    own = {f.name for f in dataclasses.fields(cls)}
    kept = {k: v for k, v in data.items() if k in own or k not in LEGACY_FLAT_FIELDS}
    return from_dict(cls, kept, path)


def _resolve(target: str) -> Callable[..., Any]:
    """The object ``"package.module:attr.sub"`` names."""
    module, _, attrs = target.partition(":")
    obj: Any = importlib.import_module(module)
    for attr in attrs.split("."):
        obj = getattr(obj, attr)
    return obj


#: fields of the one flat config that served every type before the registry: a recipe or run
#: config of one type may carry the others' (they never had an effect there), so they are dropped
LEGACY_FLAT_FIELDS = frozenset({
    "d_model", "n_layers", "n_heads", "dropout", "cnn_channels", "image_size", "image_keys", "use_images",
    "use_environment_state", "vocab_buckets", "max_tokens", "time_beta", "ema_decay", "pretrained_path",
    "tokenizer_path", "max_action_dim", "max_state_dim", "freeze_vision_encoder", "train_expert_only", "dtype",
    "overrides",
})
