"""A tiny deterministic text encoder: hashed word n-grams through a fixed random projection.

What it is: each lower-cased word unigram and bigram is hashed (BLAKE2b, so the result is the same
in every process and on every machine) to a seed that draws its own Gaussian vector in R^D; a
caption's embedding is the L2-normalised sum of its n-gram vectors. This is feature hashing
followed by a random projection of the (unbounded) n-gram count vector.

What it is not: a language model. Captions that share words get similar embeddings, paraphrases
with different words ("walks" vs "strolls") do not. Use it for fast tests, smoke runs and as a
zero-dependency fallback; train real models with :class:`~sceneadapt.text.MiniLMEncoder` or
:class:`~sceneadapt.text.CLIPTextEncoder`.
"""

from __future__ import annotations

import hashlib
import re
from functools import lru_cache
from typing import Sequence

import numpy as np
import torch

from sceneadapt.text.base import encode_nonempty

_WORD = re.compile(r"[a-z0-9']+")


class HashTextEncoder:
    """Bag of hashed word uni/bigrams -> fixed random projection, ``(B, dim)`` unit vectors.

    ``seed`` selects the projection; ``name`` (``hash-<dim>-s<seed>``) keys the embedding cache.
    """

    def __init__(self, dim: int = 384, seed: int = 0, ngrams: int = 2):
        if dim < 1 or ngrams < 1:
            raise ValueError("dim and ngrams must be >= 1")
        self.dim = int(dim)
        self.seed = int(seed)
        self.ngrams = int(ngrams)
        self.name = f"hash-{self.dim}-s{self.seed}" + ("" if ngrams == 2 else f"-n{ngrams}")
        # One cache per instance: n-gram vectors depend on (dim, seed).
        self._vector = lru_cache(maxsize=65536)(self._ngram_vector)

    def _ngram_vector(self, gram: str) -> np.ndarray:
        digest = hashlib.blake2b(f"{self.seed}\x00{gram}".encode(), digest_size=8).digest()
        rng = np.random.default_rng(int.from_bytes(digest, "little"))
        return rng.standard_normal(self.dim)

    def _grams(self, text: str) -> list[str]:
        words = _WORD.findall(text.lower())
        grams = []
        for n in range(1, self.ngrams + 1):
            grams += [" ".join(words[i : i + n]) for i in range(len(words) - n + 1)]
        return grams

    def _encode(self, texts: list[str]) -> torch.Tensor:
        out = np.zeros((len(texts), self.dim))
        for row, text in enumerate(texts):
            for g in self._grams(text):
                out[row] += self._vector(g)
        norm = np.linalg.norm(out, axis=1, keepdims=True)
        # A caption of punctuation only has no n-grams: it stays zero like the null text.
        out = np.divide(out, norm, out=np.zeros_like(out), where=norm > 0)
        return torch.from_numpy(out.astype(np.float32))

    def encode(self, texts: Sequence[str]) -> torch.Tensor:
        """``texts`` (B,) -> ``(B, dim)`` float32; ``""`` -> zeros."""
        return encode_nonempty(texts, self.dim, self._encode)

    def __repr__(self) -> str:
        return f"HashTextEncoder(dim={self.dim}, seed={self.seed}, ngrams={self.ngrams})"
