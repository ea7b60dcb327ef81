"""Text-embedding cache: one safetensors file per encoder, rows keyed by a hash of (encoder, text).

File layout (no pickle; written through :func:`sceneadapt.io.atomic_path`):
    digests     (N, 16) uint8    BLAKE2b-128 of ``encoder.name + "\\0" + text``
    embeddings  (N, D)  float32
    metadata    {"format": "sceneadapt-text-cache/1", "encoder": name, "dim": D}

:class:`CachedTextEncoder` wraps any :class:`~sceneadapt.text.TextEncoder` and is one itself, so
a DataModule encodes each caption of a 29k-clip corpus once, ever, and later runs read them back.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from sceneadapt.errors import InputError
from sceneadapt.io import atomic_path
from sceneadapt.text.base import TextEncoder, check_texts

log = logging.getLogger(__name__)

CACHE_FORMAT = "sceneadapt-text-cache/1"


def text_digest(encoder_name: str, text: str) -> bytes:
    """16-byte key of one caption under one encoder."""
    return hashlib.blake2b(f"{encoder_name}\x00{text}".encode(), digest_size=16).digest()


def cache_file_for(cache_dir: str | os.PathLike, encoder_name: str) -> Path:
    """``<cache_dir>/<readable-name>-<hash>.safetensors`` (the hash keeps distinct names apart)."""
    slug = re.sub(r"[^A-Za-z0-9_.-]+", "_", encoder_name)[:48]
    short = hashlib.blake2b(encoder_name.encode(), digest_size=4).hexdigest()
    return Path(cache_dir) / f"{slug}-{short}.safetensors"


class EmbeddingCache:
    """In-memory map digest -> row, backed by one safetensors file for one encoder."""

    def __init__(self, path: str | os.PathLike, encoder_name: str, dim: int):
        self.path = Path(path)
        self.encoder_name = encoder_name
        self.dim = int(dim)
        self._rows: dict[bytes, int] = {}
        self._emb = np.zeros((0, self.dim), np.float32)
        self._saved = 0  # rows already on disk
        self._merge_from_disk()
        self._saved = len(self._rows)

    def __len__(self) -> int:
        return len(self._rows)

    def _read_file(self) -> tuple[np.ndarray, np.ndarray] | None:
        if not self.path.is_file():
            return None
        from safetensors import SafetensorError, safe_open

        try:
            with safe_open(str(self.path), framework="np") as f:
                meta = f.metadata() or {}
                digests, emb = f.get_tensor("digests"), f.get_tensor("embeddings")
        except (SafetensorError, OSError, KeyError, ValueError) as e:
            log.warning("%s: unreadable text-embedding cache (%s); it will be rebuilt", self.path, e)
            return None
        ok = (
            meta.get("format") == CACHE_FORMAT
            and meta.get("encoder") == self.encoder_name
            and digests.ndim == 2 and digests.shape[1] == 16 and digests.dtype == np.uint8
            and emb.shape == (digests.shape[0], self.dim) and emb.dtype == np.float32
        )
        if not ok:
            log.warning("%s: text-embedding cache for another encoder or format; it will be rebuilt", self.path)
            return None
        return digests, emb

    def _merge_from_disk(self) -> None:
        """Add rows another process saved meanwhile (so concurrent writers lose nothing of their own)."""
        got = self._read_file()
        if got is None:
            return
        digests, emb = got
        new = [i for i, d in enumerate(map(bytes, digests)) if d not in self._rows]
        if new:
            self._append([bytes(digests[i]) for i in new], emb[new])

    def _append(self, keys: list[bytes], emb: np.ndarray) -> None:
        start = self._emb.shape[0]
        self._emb = np.concatenate([self._emb, np.asarray(emb, np.float32).reshape(-1, self.dim)])
        for j, k in enumerate(keys):
            self._rows[k] = start + j

    def get(self, texts: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
        """``(found (B,) bool, emb (B, D) float32)``; rows of missing texts are zeros."""
        out = np.zeros((len(texts), self.dim), np.float32)
        found = np.zeros(len(texts), bool)
        for i, t in enumerate(texts):
            r = self._rows.get(text_digest(self.encoder_name, t))
            if r is not None:
                out[i], found[i] = self._emb[r], True
        return found, out

    def put(self, texts: Sequence[str], emb: np.ndarray) -> None:
        keys = [text_digest(self.encoder_name, t) for t in texts]
        fresh = {k: i for i, k in enumerate(keys) if k not in self._rows}
        if fresh:
            self._append(list(fresh), np.asarray(emb, np.float32)[list(fresh.values())])

    def save(self) -> None:
        """Write the whole table atomically (after merging what is on disk now)."""
        if len(self._rows) == self._saved:
            return
        self._merge_from_disk()
        from safetensors.numpy import save_file

        order = sorted(self._rows.items(), key=lambda kv: kv[1])
        digests = np.frombuffer(b"".join(k for k, _ in order), np.uint8).reshape(-1, 16)
        emb = np.ascontiguousarray(self._emb[[r for _, r in order]])
        meta = {"format": CACHE_FORMAT, "encoder": self.encoder_name, "dim": str(self.dim)}
        try:
            with atomic_path(self.path) as tmp:
                save_file({"digests": digests.copy(), "embeddings": emb}, str(tmp), metadata=meta)
        except (InputError, OSError) as e:  # a read-only or full cache folder only costs speed
            log.warning("%s: cannot write the text-embedding cache (%s); continuing without saving", self.path, e)
        self._saved = len(self._rows)


class CachedTextEncoder:
    """A :class:`TextEncoder` that looks captions up in an :class:`EmbeddingCache` first.

    Missing captions are encoded by ``encoder`` in chunks of ``chunk`` and the file is saved
    every ``save_every`` new rows and at the end of each ``encode`` call.
    """

    def __init__(self, encoder: TextEncoder, cache_dir: str | os.PathLike, chunk: int = 1024, save_every: int = 16384):
        self.encoder = encoder
        self.name = encoder.name
        self.dim = encoder.dim
        self.chunk = int(chunk)
        self.save_every = int(save_every)
        self.cache = EmbeddingCache(cache_file_for(cache_dir, encoder.name), encoder.name, encoder.dim)

    def encode(self, texts: Sequence[str]) -> torch.Tensor:
        """``texts`` (B,) -> ``(B, D)`` float32, identical to ``encoder.encode(texts)``."""
        texts = check_texts(texts)
        found, emb = self.cache.get(texts)
        missing = list(dict.fromkeys(t for t, f in zip(texts, found) if not f))
        if missing:
            if len(missing) > self.chunk:
                log.info("encoding %d new captions with %s", len(missing), self.name)
            pending = 0
            for i in range(0, len(missing), self.chunk):
                part = missing[i : i + self.chunk]
                self.cache.put(part, self.encoder.encode(part).numpy())
                pending += len(part)
                if pending >= self.save_every:
                    self.cache.save()
                    pending = 0
            self.cache.save()
            found, emb = self.cache.get(texts)
        return torch.from_numpy(emb)

    def __repr__(self) -> str:
        return f"CachedTextEncoder({self.encoder!r}, cache={self.cache.path})"
