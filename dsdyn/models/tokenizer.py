"""A tokenizer of our own for instructions: words hashed into a fixed vocabulary (nothing to download).

DynBench instructions are short and few; a stable hash (CRC32) of each lower-cased word gives ids
that are the same on every machine and need no vocabulary file.
"""

from __future__ import annotations

import re
import zlib

import numpy as np

PAD = 0
_WORD = re.compile(r"[a-z0-9]+")


def tokenize(text: str, vocab_size: int, max_len: int) -> tuple[np.ndarray, np.ndarray]:
    """Token ids (max_len,) int64 and a mask (max_len,) bool of real tokens; long texts are cut."""
    words = _WORD.findall(text.lower())[:max_len]
    ids = np.zeros(max_len, np.int64)
    for i, word in enumerate(words):
        ids[i] = 1 + zlib.crc32(word.encode()) % (vocab_size - 1)
    mask = np.zeros(max_len, bool)
    mask[: len(words)] = True
    return ids, mask
