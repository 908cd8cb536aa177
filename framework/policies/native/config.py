"""``policy: native``: barrierflow's small CPU-friendly VLA, its config and registration."""

from __future__ import annotations

from dataclasses import dataclass, field

from barrierflow.config.base import ConfigError
from barrierflow.config.policy import PolicyConfig, PolicyType


@dataclass
class NativeConfig(PolicyConfig):
    """The native policy: ``d_model``/``n_layers``/``n_heads``/``dropout`` (action-expert
    transformer), ``cnn_channels`` and ``image_size`` (image encoder; images are resized to
    it), ``image_keys`` (cameras used; None: all), ``use_images``/``use_environment_state``
    (``environment_state`` = object poses when the dataset has them),
    ``vocab_buckets``/``max_tokens`` (hashed instruction tokens), ``time_beta`` (π0's
    Beta(α, β) time distribution), ``ema_decay`` (an exponential moving average of the
    weights, kept beside them and used for sampling; 0 disables)."""

    type: str = "native"
    d_model: int = 128
    n_layers: int = 3
    n_heads: int = 4
    dropout: float = 0.0
    cnn_channels: list[int] = field(default_factory=lambda: [16, 32, 64])
    image_size: int = 64
    image_keys: list[str] | None = None
    use_images: bool = True
    use_environment_state: bool = True
    vocab_buckets: int = 1024
    max_tokens: int = 16
    time_beta: tuple[float, float] = (1.5, 1.0)
    ema_decay: float = 0.0

    def validate(self) -> None:
        """Raise a ConfigError naming the first invalid field."""
        super().validate()
        for name in ("d_model", "n_layers", "n_heads", "image_size", "vocab_buckets", "max_tokens"):
            if getattr(self, name) < 1:
                raise ConfigError(f"policy.{name}={getattr(self, name)}: must be >= 1")
        if self.d_model % self.n_heads:
            raise ConfigError(f"policy.d_model={self.d_model}: must be divisible by n_heads={self.n_heads}")
        if not self.cnn_channels or min(self.cnn_channels) < 1:
            raise ConfigError(f"policy.cnn_channels={self.cnn_channels}: expected positive counts")
        if min(self.time_beta) <= 0:
            raise ConfigError(f"policy.time_beta={self.time_beta}: Beta parameters must be > 0")
        if not 0 <= self.dropout < 1:
            raise ConfigError(f"policy.dropout={self.dropout}: must be in [0, 1)")
        if not 0 <= self.ema_decay < 1:
            raise ConfigError(f"policy.ema_decay={self.ema_decay}: must be in [0, 1) (0 disables)")


POLICY = PolicyType(
    name="native",
    config=NativeConfig,
    module="barrierflow.policies.native.module:NativePolicyModule.from_dataset",
    loader="barrierflow.policies.native.module:load_flow_policy",
    export="barrierflow.policies.native.module:sampling_weights",
)
