"""The native policy's encoder call: PyTorch's own ``nn.TransformerEncoder`` is the truth, bit for bit."""

import pytest
import torch
from torch import nn

from barrierflow.policies.native.model import encode


def _encoder(layers=3, d=32, heads=4):
    torch.manual_seed(0)
    layer = nn.TransformerEncoderLayer(d, heads, 4 * d, 0.1, activation="gelu", batch_first=True, norm_first=True)
    return nn.TransformerEncoder(layer, layers, enable_nested_tensor=False).eval()


def _inputs(batch, seq=20, d=32, seed=1):
    gen = torch.Generator().manual_seed(seed)
    pad = torch.rand(batch, seq, generator=gen) < 0.3
    pad[:, -5:] = False  # the action tokens are never padding
    return torch.randn(batch, seq, d, generator=gen), pad


@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize("mode", ["inference_mode", "no_grad"])
def test_fused_layers_equal_the_module_bit_for_bit(batch, mode):
    encoder = _encoder()
    src, pad = _inputs(batch)
    with getattr(torch, mode)():
        assert torch.equal(encode(encoder, src, pad), encoder(src, src_key_padding_mask=pad))


def test_training_autograd_and_hooks_run_the_module():
    encoder = _encoder()
    src, pad = _inputs(2)
    calls = []
    handle = encoder.layers[1].linear1.register_forward_hook(lambda m, i, o: calls.append(1))
    with torch.no_grad():
        out = encode(encoder, src, pad)
        assert calls == [1]  # the module ran (its own fast path sees the hook and takes the Python path)
        assert torch.equal(out, encoder(src, src_key_padding_mask=pad))
    handle.remove()
    out = encode(encoder, src, pad)  # autograd on: gradients must reach the weights
    out.sum().backward()
    assert encoder.layers[0].linear1.weight.grad is not None
    encoder.train()
    torch.manual_seed(3)
    a = encode(encoder, src, pad)
    torch.manual_seed(3)
    assert torch.equal(a, encoder(src, src_key_padding_mask=pad))  # dropout: the module's own path
