"""The native VLA-style policy: CNN image encoder, hashed-token instruction embedding,
joint state and object poses as prefix tokens; a transformer action expert predicts the
flow-matching velocity of an H-step chunk. Implements :class:`barrierflow.flow.FlowPolicy`."""

from __future__ import annotations

import math
import weakref
from typing import Any

import torch
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE
from torch import nn
from torch.nn import functional as F  # noqa: N812

from barrierflow.flow import ActionSpace
from barrierflow.policies.native.tokenize import hash_tokens

STATE, ENV = OBS_STATE, OBS_ENV_STATE


class SpatialSoftmaxCNN(nn.Module):
    """Strided conv stack → spatial-softmax keypoints + pooled features → one token."""

    def __init__(self, in_ch: int, channels: list[int], d_model: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c = in_ch
        for out in channels:
            layers += [nn.Conv2d(c, out, 3, stride=2, padding=1), nn.GroupNorm(1, out), nn.GELU()]
            c = out
        self.net = nn.Sequential(*layers)
        self.proj = nn.Linear(3 * c, d_model)

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        f = self.net(img - 0.5)  # (B, C, h, w)
        h, w = f.shape[-2:]
        attn = f.flatten(2).softmax(-1)  # (B, C, h*w)
        ys = torch.linspace(-1, 1, h, device=f.device, dtype=f.dtype)
        xs = torch.linspace(-1, 1, w, device=f.device, dtype=f.dtype)
        gy, gx = torch.meshgrid(ys, xs, indexing="ij")
        kx = (attn * gx.reshape(1, 1, -1)).sum(-1)
        ky = (attn * gy.reshape(1, 1, -1)).sum(-1)
        return self.proj(torch.cat([kx, ky, f.mean((2, 3))], dim=-1))


def time_embedding(tau: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding of τ ∈ [0, 1] (B,) → (B, dim)."""
    half = dim // 2
    # π0's periods 4e-3 … 4 (frequencies 0.25 … 250 per unit τ)
    freqs = torch.exp(torch.linspace(math.log(0.25), math.log(250.0), half, device=tau.device))
    ang = 2 * math.pi * tau.float()[:, None] * freqs[None]
    return torch.cat([ang.sin(), ang.cos()], dim=-1)


class NativePolicy(nn.Module):
    """Built from a JSON ``spec`` (see :func:`spec_from_dataset`); normalisation buffers
    hold the dataset statistics so a checkpoint is self-contained."""

    def __init__(self, spec: dict[str, Any]) -> None:
        super().__init__()
        p = spec["policy"]
        self.spec = spec
        d = p["d_model"]
        self.d_model = d
        self.chunk_shape = (int(p["chunk_size"]), int(spec["action_dim"]))
        self.image_keys: list[str] = list(spec["image_keys"])
        self.image_size = int(p["image_size"])
        self.buckets, self.max_tokens = int(p["vocab_buckets"]), int(p["max_tokens"])
        self.num_steps = int(p["num_steps"])
        for key, dim in (
            (ACTION, spec["action_dim"]),
            (STATE, spec["state_dim"]),
            (ENV, spec["env_dim"]),
        ):
            if dim:
                name = _buf(key)
                self.register_buffer(f"{name}_scale", torch.ones(dim))
                self.register_buffer(f"{name}_shift", torch.zeros(dim))
        self.state_proj = nn.Linear(spec["state_dim"], d) if spec["state_dim"] else None
        self.env_proj = nn.Linear(spec["env_dim"], d) if spec["env_dim"] else None
        self.cams = nn.ModuleDict(
            {
                _buf(k): SpatialSoftmaxCNN(spec["image_channels"], list(p["cnn_channels"]), d)
                for k in self.image_keys
            }
        )
        self.tokens = nn.Embedding(self.buckets, d)
        self.prefix_type = nn.Embedding(4, d)  # text, state, env, image
        n = self.chunk_shape[1]
        self.action_in = nn.Linear(n, d)
        self.action_pos = nn.Parameter(torch.randn(self.chunk_shape[0], d) * 0.02)
        self.time_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        layer = nn.TransformerEncoderLayer(
            d,
            p["n_heads"],
            4 * d,
            p["dropout"],
            activation="gelu",
            batch_first=True,
            norm_first=True,
        )
        self.expert = nn.TransformerEncoder(layer, p["n_layers"], enable_nested_tensor=False)
        self.out_norm = nn.LayerNorm(d)
        self.action_out = nn.Linear(d, n)

    # --- normalisation --------------------------------------------------------------------
    def set_stats(self, stats: dict[str, dict[str, Any]], mode: str) -> None:
        """Fill the normalisation buffers from LeRobot dataset stats (``mode`` as LeRobot)."""
        for key in (ACTION, STATE, ENV):
            name = _buf(key)
            if not hasattr(self, f"{name}_scale"):
                continue
            space = ActionSpace.from_stats(mode, _safe_stats(mode, stats[key]))
            getattr(self, f"{name}_scale").copy_(space.scale.float())
            getattr(self, f"{name}_shift").copy_(space.shift.float())

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        """Physical → normalised for feature ``key``."""
        name = _buf(key)
        return (x - getattr(self, f"{name}_shift")) / getattr(self, f"{name}_scale")

    @property
    def action_space(self) -> ActionSpace:
        """Normalised policy space ↔ physical actions (the dataset's units)."""
        return ActionSpace(
            self.action_scale.detach().cpu().double(), self.action_shift.detach().cpu().double()
        )

    # --- FlowPolicy -----------------------------------------------------------------------
    def condition(self, observation: dict[str, Any]) -> dict[str, torch.Tensor]:
        """Prefix tokens ``(B, P, d)`` and their padding mask from a (batched) observation."""
        obs = _batched(observation, self)
        state = obs.get(STATE)
        B = state.shape[0] if state is not None else obs[self.image_keys[0]].shape[0]
        device = self.tokens.weight.device
        task = obs.get("task", "")
        tasks = [task] * B if isinstance(task, str) else list(task)
        ids, pad = hash_tokens(tasks, self.buckets, self.max_tokens)
        parts = [self.tokens(ids.to(device)) + self.prefix_type.weight[0]]
        masks = [pad.to(device)]
        if self.state_proj is not None:
            parts.append(
                (
                    self.state_proj(self.normalize(STATE, state.float()))
                    + self.prefix_type.weight[1]
                )[:, None]
            )
        if self.env_proj is not None:
            env = self.normalize(ENV, obs[ENV].float())
            parts.append((self.env_proj(env) + self.prefix_type.weight[2])[:, None])
        for key in self.image_keys:
            img = obs[key].float()
            if img.shape[-1] != self.image_size or img.shape[-2] != self.image_size:
                img = F.interpolate(
                    img,
                    size=(self.image_size, self.image_size),
                    mode="bilinear",
                    align_corners=False,
                )
            parts.append((self.cams[_buf(key)](img) + self.prefix_type.weight[3])[:, None])
        masks += [torch.zeros(B, p.shape[1], dtype=torch.bool, device=device) for p in parts[1:]]
        return {"tokens": torch.cat(parts, 1), "pad": torch.cat(masks, 1)}

    def velocity(
        self, z: torch.Tensor, tau: torch.Tensor, condition: dict[str, torch.Tensor]
    ) -> torch.Tensor:
        """Canonical velocity (τ = 0 noise → 1 data) of the normalised chunk ``z`` (B, H, n)."""
        prefix, pad = condition["tokens"], condition["pad"]
        if prefix.shape[0] != z.shape[0]:  # one observation, several samples
            prefix = prefix.expand(z.shape[0], -1, -1)
            pad = pad.expand(z.shape[0], -1)
        t = self.time_mlp(time_embedding(tau.to(z.device), self.d_model).to(prefix.dtype))
        x = self.action_in(z.to(prefix.dtype)) + self.action_pos + t[:, None]
        seq = torch.cat([prefix, x], 1)
        mask = torch.cat(
            [pad, torch.zeros(z.shape[0], z.shape[1], dtype=torch.bool, device=z.device)], 1
        )
        h = encode(self.expert, seq, mask)[:, -z.shape[1] :]
        return self.action_out(self.out_norm(h)).to(z.dtype)


def encode(encoder: nn.TransformerEncoder, src: torch.Tensor, pad: torch.Tensor) -> torch.Tensor:
    """``encoder(src, src_key_padding_mask=pad)``, bit for bit. At inference the module's own fast path calls one
    fused kernel per layer, after eligibility checks that walk every submodule for hooks on each call: at batch 1
    on the arm recipes those checks cost about a quarter of the unfiltered chunk. Here the kernel is called
    directly whenever that fast path would be taken; anything else (training, autograd, autocast, hooks, ...) runs
    the module."""
    if not _fused_eligible(encoder, src):
        return encoder(src, src_key_padding_mask=pad)
    mask = torch.zeros_like(pad, dtype=src.dtype).masked_fill_(pad, float("-inf"))  # as the module converts it
    x = src
    for layer in encoder.layers:
        attn = layer.self_attn
        x = torch._transformer_encoder_layer_fwd(
            x, attn.embed_dim, attn.num_heads, attn.in_proj_weight, attn.in_proj_bias, attn.out_proj.weight,
            attn.out_proj.bias, layer.activation_relu_or_gelu == 2, layer.norm_first, layer.norm1.eps,
            layer.norm1.weight, layer.norm1.bias, layer.norm2.weight, layer.norm2.bias, layer.linear1.weight,
            layer.linear1.bias, layer.linear2.weight, layer.linear2.bias, mask, 1,  # 1: a key-padding mask
        )
    return x if encoder.norm is None else encoder.norm(x)


def _fused_eligible(encoder: nn.TransformerEncoder, src: torch.Tensor) -> bool:
    """Whether :class:`nn.TransformerEncoderLayer`'s fast path would run every layer of ``encoder`` on ``src``."""
    if (
        encoder.training
        or torch.is_grad_enabled()
        or torch.is_autocast_enabled()
        or not torch.backends.mha.get_fastpath_enabled()
        or src.dim() != 3
        or src.is_nested
        or src.device.type not in ("cpu", "cuda")
        or not hasattr(torch, "_transformer_encoder_layer_fwd")
    ):
        return False
    if _hooked(encoder):
        return False
    return all(
        isinstance(layer, nn.TransformerEncoderLayer)
        and layer.self_attn.batch_first
        and layer.self_attn._qkv_same_embed_dim
        and layer.self_attn.in_proj_bias is not None
        and layer.activation_relu_or_gelu
        and layer.norm1.eps == layer.norm2.eps
        and layer.self_attn.num_heads % 2 == 0
        for layer in encoder.layers
    )


_SUBMODULES: weakref.WeakKeyDictionary[nn.Module, tuple[nn.Module, ...]] = weakref.WeakKeyDictionary()


def _hooked(module: nn.Module) -> bool:
    """Whether a forward hook would see ``module`` or a submodule run (the submodules listed once per module)."""
    from torch.nn.modules import module as module_state

    if module_state._global_forward_hooks or module_state._global_forward_pre_hooks:
        return True
    if module not in _SUBMODULES:
        _SUBMODULES[module] = tuple(module.modules())
    return any(m._forward_hooks or m._forward_pre_hooks for m in _SUBMODULES[module])


def _buf(key: str) -> str:
    return {ACTION: "action", STATE: "state", ENV: "env"}.get(key, key.replace(".", "_"))


def _safe_stats(mode: str, stats: dict[str, Any]) -> dict[str, torch.Tensor]:
    """Stats with a floor on the spread, so constant dimensions do not divide by zero."""
    s = {k: torch.as_tensor(v, dtype=torch.float64).flatten() for k, v in stats.items()}
    if "std" in s:
        s["std"] = s["std"].clamp_min(1e-3)
    for lo, hi in (("min", "max"), ("q01", "q99")):
        if lo in s and hi in s:
            s[hi] = torch.maximum(s[hi], s[lo] + 2e-3)
    return s


def _batched(observation: dict[str, Any], policy: NativePolicy) -> dict[str, Any]:
    out = dict(observation)
    for key in (STATE, ENV):
        if key in out and out[key] is not None:
            t = torch.as_tensor(out[key])
            out[key] = (t[None] if t.dim() == 1 else t).to(policy.tokens.weight.device)
    for key in policy.image_keys:
        t = torch.as_tensor(out[key])
        if t.dim() == 3:
            t = t[None]
        if t.dtype == torch.uint8:
            t = t.float() / 255
        if t.shape[-1] in (1, 3) and t.shape[1] not in (1, 3):  # HWC → CHW
            t = t.permute(0, 3, 1, 2)
        out[key] = t.to(policy.tokens.weight.device)
    return out
