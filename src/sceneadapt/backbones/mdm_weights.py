"""MDM's released state dict (``model000475000.pt``) -> our :class:`~sceneadapt.backbones.MDM`'s.

The two networks compute the same function (docs/facts.md §2.1); only some module names differ:

=====================================  ======================================
MDM key                                ours
=====================================  ======================================
``input_process.poseEmbedding.*``      ``input_process.*``
``output_process.poseFinal.*``         ``output_process.*``
``embed_timestep.time_embed.{0,2}.*``  the same
``embed_text.*``                       the same
``seqTransEncoder.layers.<i>.*``       the same
``sequence_pos_encoder.pe``            not stored: our table is the same function (checked)
``embed_timestep.sequence_pos_encoder.pe``  the same table, saved twice by MDM (checked)
``clip_model.*``                       not part of the backbone (the text encoder is separate)
=====================================  ======================================

MDM's frames enter as ``(B, 263, 1, T)`` and ours as ``(B, T, 263)``; the per-frame Linear is the same.
The mapping is strict: every key that is neither mapped nor listed above, and every key of ours left
without a value, is reported, one per line.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import torch
from torch import Tensor

from sceneadapt.backbones.mdm import sinusoidal_table

RENAMES = {
    "input_process.poseEmbedding.": "input_process.",
    "output_process.poseFinal.": "output_process.",
}
PE_KEYS = ("sequence_pos_encoder.pe", "embed_timestep.sequence_pos_encoder.pe")
SKIPPED_PREFIXES = ("clip_model.",)
PE_TOLERANCE = 1e-5  # float32 sin/cos of the same products differ by an ulp or so across CPUs


@dataclass(frozen=True)
class MDMShape:
    """The architecture read off an MDM state dict (``num_heads`` is not in the tensors: MDM's is 4)."""

    nfeats: int
    text_dim: int
    latent_dim: int
    num_layers: int
    ff_size: int


class MDMKeyError(ValueError):
    """The state dict is not MDM's ``trans_enc`` network; ``problems`` holds one line per fault."""

    def __init__(self, problems: list[str]):
        super().__init__("\n".join(problems))
        self.problems = problems


def mdm_shape(state: Mapping[str, Tensor]) -> MDMShape:
    """The widths and depth of the MDM network whose weights are ``state``."""
    need = ("input_process.poseEmbedding.weight", "embed_text.weight", "seqTransEncoder.layers.0.linear1.weight")
    missing = [k for k in need if k not in state]
    if missing:
        hint = " (a transformer-decoder / GRU MDM? only arch 'trans_enc' is supported)" if any(
            k.startswith(("seqTransDecoder.", "gru.")) for k in state) else ""
        raise MDMKeyError([f"missing key {k}{hint}" for k in missing])
    latent, nfeats = state["input_process.poseEmbedding.weight"].shape
    layers = 1 + max(int(k.split(".")[2]) for k in state if k.startswith("seqTransEncoder.layers."))
    return MDMShape(
        nfeats=int(nfeats),
        text_dim=int(state["embed_text.weight"].shape[1]),
        latent_dim=int(latent),
        num_layers=int(layers),
        ff_size=int(state["seqTransEncoder.layers.0.linear1.weight"].shape[0]),
    )


def convert_mdm_state_dict(state: Mapping[str, Tensor], ours: Mapping[str, Tensor]) -> dict[str, Tensor]:
    """Map MDM's ``state`` onto the keys of ``ours`` (our backbone's ``state_dict()``).

    Raises :class:`MDMKeyError` listing every unknown key, every key of ours without a value, every
    shape mismatch and a positional table that is not the sinusoidal one.
    """
    problems: list[str] = []
    out: dict[str, Tensor] = {}
    for key, value in state.items():
        if key.startswith(SKIPPED_PREFIXES):
            continue
        if key in PE_KEYS:
            problems += _check_pe(key, value)
            continue
        new = key
        for old, rep in RENAMES.items():
            if key.startswith(old):
                new = rep + key[len(old):]
        if new not in ours:
            problems.append(f"unknown key {key}")
            continue
        if tuple(value.shape) != tuple(ours[new].shape):
            problems.append(f"key {key} has shape {tuple(value.shape)}, expected {tuple(ours[new].shape)}")
            continue
        out[new] = value.detach().to(torch.float32)
    problems += [f"missing key {_mdm_name(k)}" for k in ours if k not in out]
    if problems:
        raise MDMKeyError(problems)
    return out


def _mdm_name(key: str) -> str:
    """Our key in MDM's naming (for messages about MDM's file)."""
    for old, rep in RENAMES.items():
        if key.startswith(rep):
            return old + key[len(rep):]
    return key


def _check_pe(key: str, pe: Tensor) -> list[str]:
    """MDM saves its table as ``(max_len, 1, d)``; it must equal ours on the rows both have."""
    if pe.ndim != 3 or pe.shape[1] != 1:
        return [f"key {key} has shape {tuple(pe.shape)}, expected (max_len, 1, d)"]
    table = pe[:, 0].to(torch.float32)
    ref = sinusoidal_table(table.shape[0], table.shape[1])
    err = float((table - ref).abs().max())
    if err > PE_TOLERANCE:
        return [f"key {key} is not the sinusoidal table (max difference {err:.2e})"]
    return []
