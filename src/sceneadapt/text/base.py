"""The text-encoder contract every stage and DataModule relies on.

An encoder maps a list of captions to one embedding per caption, ``(B, D)`` float32 on the CPU.
The empty string is the *null text* of classifier-free guidance (MDM ``cond_mask_prob``): every
encoder returns an exact zero vector for it, so a dropped caption and a missing caption look the
same to the backbone (docs/facts.md §2.2).
"""

from __future__ import annotations

from typing import Protocol, Sequence, runtime_checkable

import torch


@runtime_checkable
class TextEncoder(Protocol):
    """``encode(texts) -> (B, D)`` float32 CPU tensor; ``""`` encodes to zeros.

    ``name`` identifies the encoder *and its weights* (it keys the embedding cache), ``dim`` is D.
    """

    name: str
    dim: int

    def encode(self, texts: Sequence[str]) -> torch.Tensor: ...


def check_texts(texts: Sequence[str]) -> list[str]:
    """Refuse a bare string (a common slip that would encode one caption per character)."""
    if isinstance(texts, str):
        raise TypeError("encode() takes a list of captions, not a single string")
    out = list(texts)
    for t in out:
        if not isinstance(t, str):
            raise TypeError(f"captions must be str, got {type(t).__name__}")
    return out


def encode_nonempty(texts: Sequence[str], dim: int, encode_fn) -> torch.Tensor:
    """Run ``encode_fn`` on the non-empty captions only and put zeros (the null text) elsewhere.

    ``encode_fn(list[str]) -> (N, dim)``; the result is ``(B, dim)`` float32 on the CPU.
    """
    texts = check_texts(texts)
    out = torch.zeros(len(texts), dim, dtype=torch.float32)
    keep = [i for i, t in enumerate(texts) if t.strip()]
    if keep:
        emb = encode_fn([texts[i] for i in keep])
        emb = torch.as_tensor(emb).detach().to("cpu", torch.float32)
        if emb.shape != (len(keep), dim):
            raise RuntimeError(f"text encoder returned {tuple(emb.shape)}, expected ({len(keep)}, {dim})")
        out[keep] = emb
    return out
