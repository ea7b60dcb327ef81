"""The text-embedding cache: same values as the encoder, each caption encoded once, atomic safetensors."""

from __future__ import annotations

import logging

import numpy as np
import torch
from safetensors.numpy import load_file

from sceneadapt.text import CachedTextEncoder, EmbeddingCache, HashTextEncoder, build_text_encoder, text_digest
from sceneadapt.text.cache import cache_file_for


class CountingEncoder(HashTextEncoder):
    """Counts how many captions actually reach the encoder."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.seen: list[str] = []

    def encode(self, texts):
        self.seen += list(texts)
        return super().encode(texts)


CAPTIONS = ["a person walks", "", "a person runs in a circle", "a person walks", "someone sits down"]


def test_cache_matches_encoder_and_encodes_once(tmp_path):
    inner = CountingEncoder(dim=32)
    cached = CachedTextEncoder(inner, tmp_path, chunk=2)
    first = cached.encode(CAPTIONS)
    assert torch.equal(first, HashTextEncoder(dim=32).encode(CAPTIONS))
    assert sorted(inner.seen) == sorted(set(CAPTIONS))  # duplicates encoded once
    inner.seen.clear()
    assert torch.equal(cached.encode(CAPTIONS[::-1]), first.flip(0))
    assert inner.seen == []
    # A fresh process reads the file back: no encoder calls at all.
    again = CountingEncoder(dim=32)
    assert torch.equal(CachedTextEncoder(again, tmp_path).encode(CAPTIONS), first)
    assert again.seen == []
    assert cached.name == inner.name and cached.dim == 32


def test_cache_file_is_plain_safetensors_and_atomic(tmp_path):
    CachedTextEncoder(HashTextEncoder(dim=8), tmp_path).encode(["a", "b c"])
    files = list(tmp_path.iterdir())
    assert [f.suffix for f in files] == [".safetensors"]  # no temp files left behind
    tensors = load_file(str(files[0]))
    assert tensors["digests"].shape == (2, 16) and tensors["digests"].dtype == np.uint8
    assert tensors["embeddings"].shape == (2, 8) and tensors["embeddings"].dtype == np.float32


def test_key_includes_encoder_name(tmp_path):
    assert text_digest("hash-8-s0", "walk") != text_digest("hash-8-s1", "walk")
    a = CachedTextEncoder(HashTextEncoder(dim=8, seed=0), tmp_path).encode(["walk"])
    b = CachedTextEncoder(HashTextEncoder(dim=8, seed=1), tmp_path).encode(["walk"])
    assert not torch.allclose(a, b)
    assert len(list(tmp_path.glob("*.safetensors"))) == 2


def test_corrupt_cache_is_rebuilt(tmp_path, caplog):
    enc = HashTextEncoder(dim=8)
    path = cache_file_for(tmp_path, enc.name)
    path.write_bytes(b"\x00garbage")
    with caplog.at_level(logging.WARNING):
        out = CachedTextEncoder(enc, tmp_path).encode(["jump"])
    assert "unreadable" in caplog.text
    assert torch.equal(out, enc.encode(["jump"]))
    assert load_file(str(path))["embeddings"].shape == (1, 8)


def test_two_writers_merge(tmp_path):
    enc = HashTextEncoder(dim=8)
    path = cache_file_for(tmp_path, enc.name)
    one, two = EmbeddingCache(path, enc.name, 8), EmbeddingCache(path, enc.name, 8)
    one.put(["walk"], enc.encode(["walk"]).numpy())
    one.save()
    two.put(["run"], enc.encode(["run"]).numpy())
    two.save()
    found, _ = EmbeddingCache(path, enc.name, 8).get(["walk", "run", "swim"])
    assert found.tolist() == [True, True, False]


def test_factory_wraps_in_cache(tmp_path):
    enc = build_text_encoder("hash:16", cache_dir=tmp_path)
    assert isinstance(enc, CachedTextEncoder)
    enc.encode(["x"])
    assert any(tmp_path.glob("*.safetensors"))


def test_unwritable_cache_folder_only_warns(tmp_path, caplog, monkeypatch):
    import sceneadapt.text.cache as cache_mod

    def refuse(path):
        raise cache_mod.InputError(path, "output folder is not writable")

    monkeypatch.setattr(cache_mod, "atomic_path", refuse)
    enc = HashTextEncoder(dim=8)
    with caplog.at_level(logging.WARNING):
        out = CachedTextEncoder(enc, tmp_path).encode(["wave"])
    assert torch.equal(out, enc.encode(["wave"])) and "cannot write" in caplog.text
