"""A byte-level tokenizer built here, for offline tests and tiny policies (no hub)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

# SmolVLM's processor looks these up by name on the tokenizer.
_IMAGE_TOKENS = {
    "fake_image_token": "<fake_token_around_image>",
    "image_token": "<image>",
    "global_image_token": "<global-img>",
    "end_of_utterance_token": "<end_of_utterance>",
}
_BASIC = ["<pad>", "<bos>", "<eos>", "<unk>"]


def make_byte_tokenizer(save_dir: str | Path | None = None) -> Any:
    """A 264-token byte-level tokenizer with SmolVLM's image tokens (saved when asked)."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    specials = _BASIC + list(_IMAGE_TOKENS.values())
    vocab = {s: i for i, s in enumerate(specials)}
    for ch in sorted(pre_tokenizers.ByteLevel.alphabet()):
        vocab[ch] = len(vocab)
    backend = Tokenizer(models.BPE(vocab=vocab, merges=[], unk_token="<unk>"))
    backend.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    backend.decoder = decoders.ByteLevel()
    backend.add_special_tokens(specials)
    tok = PreTrainedTokenizerFast(
        tokenizer_object=backend,
        pad_token="<pad>",
        bos_token="<bos>",
        eos_token="<eos>",
        unk_token="<unk>",
        extra_special_tokens=dict(_IMAGE_TOKENS),
    )
    if save_dir is not None:
        tok.save_pretrained(str(save_dir))
    return tok
