"""CLIP ViT-B/32 text tower (MDM's text encoder), loaded only from a folder on disk.

MDM encodes a caption with ``clip.encode_text`` (77-token context, truncated): the final-layer
state at the end-of-text token through ``ln_final`` and the text projection, 512-d, not normalised
(docs/facts.md §2.1). ``transformers.CLIPTextModelWithProjection.text_embeds`` is that same
quantity. We never download: the folder must hold ``config.json``, the weights and the tokenizer
files (e.g. a local copy of ``openai/clip-vit-base-patch32``). An offline tokenizer load without
``vocab.json``/``tokenizer.json`` silently returns a 2-token vocabulary that maps every word to
<|endoftext|>, so the vocabulary size is checked against the model's.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Sequence

import torch

from sceneadapt.errors import InputError
from sceneadapt.text.base import encode_nonempty
from sceneadapt.text.minilm import _force_offline

_WEIGHT_FILES = ("model.safetensors", "model.safetensors.index.json", "pytorch_model.bin")


class CLIPTextEncoder:
    """``encode(texts)`` -> ``(B, projection_dim)`` float32 (512 for ViT-B/32); ``""`` -> zeros."""

    def __init__(self, model_dir: str | os.PathLike, device: str = "cpu", batch_size: int = 256, max_length: int = 77):
        _force_offline()
        path = Path(model_dir)
        if not path.is_dir():
            raise InputError(path, "CLIP folder not found (pass a local copy of openai/clip-vit-base-patch32)")
        if not (path / "config.json").is_file():
            raise InputError(path, "no config.json: not a transformers CLIP folder")
        weights = next((path / w for w in _WEIGHT_FILES if (path / w).is_file()), None)
        if weights is None:
            raise InputError(path, "no CLIP weights (model.safetensors) in this folder; copy them there first")
        if weights.suffix == ".bin":  # a torch pickle: checked here, so hostile code is named, never run
            from sceneadapt.io import load_torch_file

            load_torch_file(weights, "weights file", mmap=True)
        from transformers import CLIPTextConfig, CLIPTextModelWithProjection, CLIPTokenizer

        try:
            config = CLIPTextConfig.from_pretrained(str(path), local_files_only=True)
            tokenizer = CLIPTokenizer.from_pretrained(str(path), local_files_only=True)
        except (OSError, ValueError, KeyError) as e:
            raise InputError(path, f"cannot read the CLIP config/tokenizer ({e})") from None
        if len(tokenizer) != config.vocab_size:
            raise InputError(
                path,
                f"tokenizer vocabulary has {len(tokenizer)} entries, the model expects {config.vocab_size} "
                "(vocab.json/merges.txt or tokenizer.json missing?)",
            )
        try:
            model = CLIPTextModelWithProjection.from_pretrained(str(path), local_files_only=True)
        except (OSError, ValueError, RuntimeError) as e:
            raise InputError(weights, f"cannot load the CLIP text weights ({e})") from None
        self.model = model.to(device).eval()
        self.tokenizer = tokenizer
        self.device = device
        self.batch_size = int(batch_size)
        self.max_length = min(int(max_length), config.max_position_embeddings)
        self.dim = int(config.projection_dim)
        # The name keys the embedding cache, so it fingerprints the weights, not just the folder name.
        stamp = hashlib.blake2b(
            (path / "config.json").read_bytes() + str(weights.stat().st_size).encode(), digest_size=4
        ).hexdigest()
        self.name = f"clip:{path.resolve().name}:{stamp}"

    def _encode(self, texts: list[str]) -> torch.Tensor:
        chunks = []
        with torch.inference_mode():
            for i in range(0, len(texts), self.batch_size):
                tok = self.tokenizer(
                    texts[i : i + self.batch_size],
                    padding=True,
                    truncation=True,
                    max_length=self.max_length,
                    return_tensors="pt",
                ).to(self.device)
                chunks.append(self.model(**tok).text_embeds.float().cpu())
        return torch.cat(chunks)

    def encode(self, texts: Sequence[str]) -> torch.Tensor:
        """``texts`` (B,) -> ``(B, D)`` float32; ``""`` -> zeros."""
        return encode_nonempty(texts, self.dim, self._encode)

    def __repr__(self) -> str:
        return f"CLIPTextEncoder(name={self.name!r}, dim={self.dim})"
