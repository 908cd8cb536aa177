"""Hashed word tokens for instructions: no vocabulary file, stable across processes."""

from __future__ import annotations

import re
import zlib
from collections.abc import Sequence

import torch

_WORD = re.compile(r"[a-z0-9]+")


def hash_tokens(
    texts: Sequence[str], buckets: int, max_tokens: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(ids (B, L), pad_mask (B, L))``; id 0 is padding, words hash to ``1..buckets-1``."""
    ids = torch.zeros(len(texts), max_tokens, dtype=torch.long)
    for i, text in enumerate(texts):
        words = _WORD.findall(text.lower())[:max_tokens]
        for j, w in enumerate(words):
            ids[i, j] = 1 + zlib.crc32(w.encode()) % (buckets - 1)
    pad = ids == 0
    pad[:, 0] = False  # an empty instruction still attends to one (padding) token
    return ids, pad
