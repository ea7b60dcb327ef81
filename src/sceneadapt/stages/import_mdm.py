"""``sceneadapt import-mdm``: a Stage 0 checkpoint from MDM's released weights.

    sceneadapt import-mdm save/humanml_trans_enc_512/model000475000.pt \\
        --clip models/clip-vit-base-patch32 --stats data/HumanML3D --out stage0_mdm.ckpt

The result is a :class:`~sceneadapt.stages.TextToMotion` checkpoint like the ones ``fit`` writes:
MDM's backbone weights (renamed, :mod:`sceneadapt.backbones.mdm_weights`), relative-root features
(``abs_root=False``, MDM's representation) normalised by the given ``Mean.npy``/``Std.npy``, and CLIP as
the text encoder. Without ``--clip`` the checkpoint names ``clip:ViT-B/32`` and the encoder folder is
given when loading (``load_stage(ckpt, text_encoder="clip:/path")``, ``generate --text-encoder``).

The weights load with ``torch.load(weights_only=True)`` (no pickle). An ``args.json`` beside them
(MDM writes one per run) supplies what the tensors cannot tell: the diffusion steps and schedule,
``mask_frames``, ``cond_mask_prob``; EMA checkpoints (``{"model", "model_avg"}``) use the average,
as MDM's samplers do. What the tensors do tell (widths, depth) is read off them.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch

from sceneadapt.errors import InputError
from sceneadapt.io import file_sha256
from sceneadapt.text.factory import MDM_CLIP

MDM_DEFAULTS = {"diffusion_steps": 1000, "noise_schedule": "cosine", "mask_frames": False, "cond_mask_prob": 0.1}


def read_mdm_weights(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """MDM's state dict from ``path`` (``weights_only=True``); EMA files give their average model."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "MDM weights not found")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises several types for foreign or torn files
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise InputError(path, f"not a readable weights file ({first[:200]})") from None
    if isinstance(obj, dict) and "model_avg" in obj:
        obj = obj["model_avg"]
    elif isinstance(obj, dict) and isinstance(obj.get("state_dict"), dict):
        obj = obj["state_dict"]
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise InputError(path, "not an MDM state dict (expected a mapping of names to tensors)")
    return dict(obj)


def read_mdm_args(weights: Path) -> dict[str, Any]:
    """The training options MDM saved as ``args.json`` beside the weights (defaults where absent)."""
    out = dict(MDM_DEFAULTS)
    path = weights.parent / "args.json"
    if path.is_file():
        try:
            saved = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise InputError(path, f"not valid JSON ({e})") from None
        if saved.get("arch", "trans_enc") != "trans_enc":
            raise InputError(path, f"arch {saved['arch']!r}: only MDM's 'trans_enc' is supported")
        out.update({k: saved[k] for k in MDM_DEFAULTS if k in saved})
    return out


def import_mdm(
    weights: str | os.PathLike,
    out: str | os.PathLike,
    *,
    stats: str | os.PathLike,
    clip: str | os.PathLike | None = None,
    num_heads: int = 4,
    **overrides: Any,
) -> Path:
    """Write a Stage 0 checkpoint at ``out`` from MDM's ``weights``; returns ``out``.

    Args:
        weights: MDM's ``model*.pt`` (a plain state dict). stats: folder with ``Mean.npy``/``Std.npy``
            (HumanML3D's, MDM's training statistics). clip: a local CLIP ViT-B/32 folder, or None to
            name it at load time. num_heads: attention heads (not in the tensors; MDM's is 4).
        overrides: ``diffusion_steps``, ``noise_schedule``, ``mask_frames``, ``cond_mask_prob`` over
            ``args.json``.
    """
    from sceneadapt.backbones.mdm import MDMConfig
    from sceneadapt.backbones.mdm_weights import MDMKeyError, convert_mdm_state_dict, mdm_shape
    from sceneadapt.diffusion import DiffusionConfig
    from sceneadapt.motion import Normalizer
    from sceneadapt.stages.checkpoint import write_checkpoint
    from sceneadapt.stages.t2m import TextToMotion

    weights = Path(weights)
    state = read_mdm_weights(weights)
    try:
        shape = mdm_shape(state)
    except MDMKeyError as e:
        raise _key_error(weights, e) from None
    if shape.nfeats != 263:
        raise InputError(weights, f"a {shape.nfeats}-feature MDM (KIT?); only HumanML3D's 263 features are supported")
    hp = {**read_mdm_args(weights), **{k: v for k, v in overrides.items() if v is not None}}
    stats_dir = Path(stats)
    norm = Normalizer.from_files(stats_dir / "Mean.npy", stats_dir / "Std.npy")
    text_encoder = f"clip:{Path(clip).resolve()}" if clip is not None else MDM_CLIP
    module = TextToMotion(
        text_encoder=text_encoder, abs_root=False, max_frames=196, fps=20.0, mask_frames=hp["mask_frames"],
        backbone=MDMConfig(latent_dim=shape.latent_dim, num_layers=shape.num_layers, num_heads=num_heads,
                           ff_size=shape.ff_size, dropout=0.1, cond_mask_prob=hp["cond_mask_prob"]),
        diffusion=DiffusionConfig(steps=hp["diffusion_steps"], noise_schedule=hp["noise_schedule"]),
    )
    if module.text_dim != shape.text_dim:
        raise InputError(clip, f"this text encoder gives {module.text_dim}-d embeddings, MDM's embed_text takes {shape.text_dim}")
    try:
        converted = convert_mdm_state_dict(state, module.backbone.state_dict())
    except MDMKeyError as e:
        raise _key_error(weights, e) from None
    module.backbone.load_state_dict(converted, strict=True)
    module.mean.copy_(torch.from_numpy(norm.mean))
    module.std.copy_(torch.from_numpy(norm.std))
    out = write_checkpoint(module, out, sceneadapt_source={"mdm_weights": weights.name, "sha256": file_sha256(weights)})
    return out


def _key_error(weights: Path, e: Exception) -> InputError:
    """One line per problem, each naming the file."""
    problems = getattr(e, "problems", [str(e)])
    err = InputError(weights, problems[0])
    err.args = ("\n".join(f"{weights}: {p}" for p in problems),)
    return err


