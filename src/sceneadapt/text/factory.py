"""``build_text_encoder(name_or_path)``: one string picks the encoder (a LightningCLI-friendly arg)."""

from __future__ import annotations

import json
import os
from pathlib import Path

from sceneadapt.errors import InputError
from sceneadapt.text.base import TextEncoder
from sceneadapt.text.cache import CachedTextEncoder

MDM_CLIP = "clip:ViT-B/32"  # MDM's encoder named without weights (an imported MDM checkpoint): 512-d
CHOICES = "'minilm', 'hash', 'hash:<dim>', 'clip:<folder>', or a folder holding a CLIP or sentence-transformers model"


def build_text_encoder(
    name_or_path: str, device: str = "cpu", cache_dir: str | os.PathLike | None = None
) -> TextEncoder:
    """Build an encoder from a name or a local model folder.

    - ``"minilm"``: :class:`MiniLMEncoder` from the bundled offline package (384-d, the default).
    - ``"hash"`` / ``"hash:<dim>"``: :class:`HashTextEncoder` (no dependencies; tests, smoke runs).
    - ``"clip:<folder>"`` or a folder whose ``config.json`` is a CLIP model: :class:`CLIPTextEncoder`.
    - a folder with ``modules.json``: :class:`MiniLMEncoder` over that sentence-transformers model.

    With ``cache_dir`` the encoder is wrapped in :class:`CachedTextEncoder`.
    """
    from sceneadapt.text.clip import CLIPTextEncoder
    from sceneadapt.text.hashing import HashTextEncoder
    from sceneadapt.text.minilm import MiniLMEncoder

    spec = str(name_or_path).strip()
    key = spec.lower()
    encoder: TextEncoder
    if key == "minilm":
        encoder = MiniLMEncoder(device=device)
    elif key == "hash" or key.startswith("hash:"):
        dim = key.partition(":")[2] or "384"
        if not dim.isdigit() or int(dim) < 1:
            raise InputError(f"text_encoder={spec}", "hash dimension must be a positive integer")
        encoder = HashTextEncoder(dim=int(dim))
    elif key == MDM_CLIP.lower():
        raise InputError(f"text_encoder={spec}", "names MDM's CLIP ViT-B/32 without a local copy; supply its folder "
                         "(load_stage(ckpt, text_encoder='clip:/path/to/clip-vit-base-patch32'), --text-encoder)")
    elif key.startswith("clip:"):
        encoder = CLIPTextEncoder(spec[5:], device=device)
    elif Path(spec).is_dir():
        path = Path(spec)
        if (path / "modules.json").is_file():
            encoder = MiniLMEncoder(path, device=device)
        elif _is_clip(path):
            encoder = CLIPTextEncoder(path, device=device)
        else:
            raise InputError(path, "neither a CLIP (config.json model_type clip) nor a sentence-transformers folder")
    else:
        raise InputError(f"text_encoder={spec}", f"unknown text encoder; use {CHOICES}")
    if cache_dir is not None:
        encoder = CachedTextEncoder(encoder, cache_dir)
    return encoder


def _is_clip(path: Path) -> bool:
    try:
        cfg = json.loads((path / "config.json").read_text())
    except (OSError, ValueError):
        return False
    return str(cfg.get("model_type", "")).startswith("clip")


def text_encoder_dim(name_or_path: str) -> int:
    """Embedding width of an encoder spec, without loading weights where the width is known
    (``minilm``: 384, ``hash[:<dim>]``); otherwise the encoder is built to ask it."""
    key = str(name_or_path).strip().lower()
    if key == "minilm":
        return 384
    if key == "hash" or key.startswith("hash:"):
        d = key.partition(":")[2] or "384"
        if not d.isdigit() or int(d) < 1:
            raise InputError(f"text_encoder={name_or_path}", "hash dimension must be a positive integer")
        return int(d)
    if key == MDM_CLIP.lower():
        return 512
    folder = Path(str(name_or_path).strip()[5:] if key.startswith("clip:") else str(name_or_path).strip())
    if (key.startswith("clip:") or _is_clip(folder)) and folder.is_dir():
        try:  # the projection width is in config.json: no need to load the weights to know it
            dim = json.loads((folder / "config.json").read_text()).get("projection_dim")
        except (OSError, ValueError):
            dim = None
        if isinstance(dim, int) and dim > 0:
            return dim
    return int(build_text_encoder(name_or_path).dim)
