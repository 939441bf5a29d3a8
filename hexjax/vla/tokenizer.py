"""A byte-level tokenizer: UTF-8 bytes shifted past three special ids. Nothing is downloaded.

ids: 0 = pad, 1 = begin, 2 = end, 3 + b for byte b (vocabulary 259). A pretrained VLM brings its
own tokenizer; this one only needs ``config.vlm.vocab_size >= 259``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hexjax.errors import ConfigError

PAD_ID, BOS_ID, EOS_ID = 0, 1, 2
_OFFSET = 3


class ByteTokenizer:
    """``encode(texts) -> (tokens (B, L) int32, mask (B, L) bool)``, padded or cut to
    ``max_len``."""

    vocab_size = 256 + _OFFSET

    def __init__(self, max_len: int):
        if max_len < 2:
            raise ConfigError(f"ByteTokenizer max_len must be >= 2 (begin + end), got {max_len}")
        self.max_len = max_len

    def encode_one(self, text: str) -> list[int]:
        body = [b + _OFFSET for b in text.encode("utf-8")][: self.max_len - 2]
        return [BOS_ID, *body, EOS_ID]

    def encode(self, texts: str | Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        if isinstance(texts, str):
            texts = [texts]
        tokens = np.full((len(texts), self.max_len), PAD_ID, np.int32)
        for row, text in enumerate(texts):
            ids = self.encode_one(text)
            tokens[row, : len(ids)] = ids
        return tokens, tokens != PAD_ID

    def decode(self, tokens: np.ndarray) -> list[str]:
        """Inverse of ``encode`` on its rows (special ids dropped; bytes cut mid-character are
        replaced)."""
        out = []
        for row in np.atleast_2d(np.asarray(tokens)):
            data = bytes(int(t) - _OFFSET for t in row if t >= _OFFSET)
            out.append(data.decode("utf-8", errors="replace"))
        return out
