"""A contrastive text–motion evaluator, trainable by a recipe, for data without released evaluator weights.

Motion side: a strided-conv stem (time / 4 by default) and a small pre-norm transformer over the
*normalised* 263-d features (the batch's ``motion``; padding masked out of attention and pooling). Text side: an MLP
projection of the batch's ``text_emb`` (the frozen text encoder's embedding). Both are L2-normalised,
so Euclidean distances (R-precision, MM-Dist, FID, Diversity) are monotone in cosine similarity,
the quantity InfoNCE trains. Loss: symmetric InfoNCE with a learnable temperature (CLIP-style,
``logit_scale`` clamped at 100), where every pair of clips with the same caption counts as a
positive (the embedded world has several clips per caption) and captionless clips are left out.

Hyperparameters are plain ints/floats so Lightning checkpoints load with ``weights_only=True``.
"""

from __future__ import annotations

import math
from typing import Any

import lightning as L
import torch
import torch.nn.functional as F
from torch import nn

from sceneadapt.errors import InputError
from sceneadapt.metrics.r_precision import RPrecision

__all__ = ["ContrastiveEvaluator", "MotionTransformerEncoder"]


def _sinusoid(t: int, width: int, device: torch.device) -> torch.Tensor:
    """(T, width) sinusoidal positions (Vaswani et al.)."""
    pos = torch.arange(t, device=device, dtype=torch.float32)[:, None]
    freq = torch.exp(torch.arange(0, width, 2, device=device, dtype=torch.float32) * (-math.log(10000.0) / width))
    pe = torch.zeros(t, width, device=device)
    pe[:, 0::2] = torch.sin(pos * freq)
    pe[:, 1::2] = torch.cos(pos * freq[: width // 2])
    return pe


class MotionTransformerEncoder(nn.Module):
    """motion (B, T, F) normalised, pad_mask (B, T) True = padded → (B, embed_dim), not normalised.

    A strided convolution stem first shortens time by ``downsample`` (1, 2 or 4; two k4/s2 convs for
    4, the T2M evaluator's unit length), so attention runs over T / downsample tokens. Padded frames
    are zeroed before the stem and padded units masked after it, so nothing past a clip's length
    reaches the embedding.
    """

    def __init__(self, features: int, width: int, layers: int, heads: int, embed_dim: int, dropout: float,
                 downsample: int = 4):
        super().__init__()
        if downsample not in (1, 2, 4):
            raise InputError("MotionTransformerEncoder", f"downsample must be 1, 2 or 4, got {downsample}")
        self.downsample, self.width = downsample, width
        if downsample == 1:
            self.stem = nn.Sequential(nn.Conv1d(features, width, 1))
        else:
            convs: list[nn.Module] = [nn.Conv1d(features, width, 4, 2, 1), nn.GELU()]
            if downsample == 4:
                convs += [nn.Conv1d(width, width, 4, 2, 1), nn.GELU()]
            self.stem = nn.Sequential(*convs)
        layer = nn.TransformerEncoderLayer(width, heads, 2 * width, dropout, activation="gelu",
                                           batch_first=True, norm_first=True)
        self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.norm = nn.LayerNorm(width)
        self.head = nn.Linear(width, embed_dim)

    def forward(self, motion: torch.Tensor, pad_mask: torch.Tensor) -> torch.Tensor:
        valid = ~pad_mask
        x = (motion * valid.unsqueeze(-1).to(motion.dtype)).transpose(1, 2)  # (B, F, T)
        h = self.stem(x).transpose(1, 2)  # (B, T', W), T' = T // downsample
        t_units = h.shape[1]
        # a unit is valid when its first frame is (pad_mask is a prefix mask: valid frames, then padding)
        units = torch.div(valid.sum(1) + self.downsample - 1, self.downsample, rounding_mode="floor")
        unit_pad = torch.arange(t_units, device=h.device)[None, :] >= units.clamp(1, t_units)[:, None]
        h = h + _sinusoid(t_units, self.width, h.device)
        h = self.norm(self.encoder(h, src_key_padding_mask=unit_pad))
        keep = (~unit_pad).unsqueeze(-1).to(h.dtype)
        pooled = (h * keep).sum(1) / keep.sum(1)  # masked mean over valid units
        return self.head(pooled)


class ContrastiveEvaluator(L.LightningModule):
    """Text–motion co-embedding trained with InfoNCE on the project's batch format.

    ``embed_motion(motion (B, T, 263) normalised, pad_mask (B, T)) → (B, embed_dim)`` and
    ``embed_text(text_emb (B, text_dim)) → (B, embed_dim)``, both unit-norm. ``text_dim`` defaults
    to the width of ``text_encoder`` (the same spec string the stage recipes use, e.g. "minilm").
    """

    def __init__(self, text_encoder: str = "minilm", text_dim: int | None = None, features: int = 263,
                 width: int = 256, layers: int = 2, heads: int = 4, embed_dim: int = 256, dropout: float = 0.1,
                 downsample: int = 4, temperature: float = 0.07, lr: float = 1e-4, weight_decay: float = 0.01,
                 r_precision_top_k: int = 3):
        super().__init__()
        if text_dim is None:  # the width of the recipe's text encoder (the batch's text_emb)
            from sceneadapt.text.factory import text_encoder_dim

            text_dim = text_encoder_dim(text_encoder)
        self.save_hyperparameters()
        # record the resolved width (LightningCLI hands save_hyperparameters the arguments as given)
        self.hparams.text_dim = int(text_dim)
        self.motion_encoder = MotionTransformerEncoder(features, width, layers, heads, embed_dim, dropout, downsample)
        self.text_projection = nn.Sequential(nn.Linear(text_dim, width), nn.GELU(), nn.Linear(width, embed_dim))
        self.logit_scale = nn.Parameter(torch.tensor(math.log(1.0 / temperature)))
        self.val_r_precision = RPrecision(top_k=r_precision_top_k)

    # ----------------------------------------------------------------------------- embedding
    def embed_motion(self, motion: torch.Tensor, pad_mask: torch.Tensor) -> torch.Tensor:
        """motion (B, T, F) normalised features, pad_mask (B, T) bool True = padded → (B, E) unit-norm."""
        where = "ContrastiveEvaluator.embed_motion"
        f = self.hparams.features
        if not isinstance(motion, torch.Tensor) or motion.ndim != 3 or motion.shape[2] != f:
            got = tuple(motion.shape) if isinstance(motion, torch.Tensor) else type(motion).__name__
            raise InputError(where, f"motion must have shape (B, T, {f}), got {got}")
        if (not isinstance(pad_mask, torch.Tensor) or pad_mask.dtype != torch.bool
                or pad_mask.shape != motion.shape[:2]):
            got = (f"{pad_mask.dtype} {tuple(pad_mask.shape)}" if isinstance(pad_mask, torch.Tensor)
                   else type(pad_mask).__name__)
            raise InputError(where, f"pad_mask must be bool of shape {tuple(motion.shape[:2])}, got {got}")
        if bool(pad_mask.all(dim=1).any()):
            raise InputError(where, "a sequence has no valid frame (pad_mask all True)")
        if motion.shape[1] < self.hparams.downsample:
            raise InputError(where, f"needs at least downsample={self.hparams.downsample} frames, "
                             f"got {motion.shape[1]}")
        if not bool(torch.isfinite(motion).all()):
            raise InputError(where, f"motion contains {int((~torch.isfinite(motion)).sum())} NaN/inf values")
        return F.normalize(self.motion_encoder(motion, pad_mask), dim=-1)

    def embed_text(self, text_emb: torch.Tensor) -> torch.Tensor:
        """text_emb (B, text_dim) from the frozen text encoder → (B, E) unit-norm."""
        d = self.hparams.text_dim
        if not isinstance(text_emb, torch.Tensor) or text_emb.ndim != 2 or text_emb.shape[1] != d:
            got = tuple(text_emb.shape) if isinstance(text_emb, torch.Tensor) else type(text_emb).__name__
            raise InputError("ContrastiveEvaluator.embed_text", f"text_emb must have shape (B, {d}), got {got}")
        if not bool(torch.isfinite(text_emb).all()):
            raise InputError("ContrastiveEvaluator.embed_text", "text_emb contains NaN/inf values")
        return F.normalize(self.text_projection(text_emb), dim=-1)

    # ----------------------------------------------------------------------------- loss
    def contrastive_loss(
        self, batch: dict[str, Any]
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor] | None:
        """Symmetric multi-positive InfoNCE over the captioned clips of ``batch``.

        Returns (loss, in-batch top-1 text→motion accuracy, text embeddings, motion embeddings), or
        None when fewer than two clips have a caption.
        """
        captioned = [i for i, t in enumerate(batch["text"]) if t]
        if len(captioned) < 2:
            return None
        idx = torch.tensor(captioned, device=batch["motion"].device)
        texts = [batch["text"][i] for i in captioned]
        t = self.embed_text(batch["text_emb"][idx])
        m = self.embed_motion(batch["motion"][idx], batch["pad_mask"][idx])
        scale = self.logit_scale.clamp(max=math.log(100.0)).exp()
        logits = scale * t @ m.T  # (N, N): text i vs motion j
        same = torch.tensor([[a == b for b in texts] for a in texts], device=logits.device)
        neg_inf = torch.finfo(logits.dtype).min

        def nce(lg: torch.Tensor) -> torch.Tensor:  # −log(Σ_pos exp / Σ_all exp), per row
            return (torch.logsumexp(lg, 1) - torch.logsumexp(lg.masked_fill(~same, neg_inf), 1)).mean()

        loss = 0.5 * (nce(logits) + nce(logits.T))
        top1 = same[torch.arange(len(texts)), logits.argmax(1)].float().mean()
        return loss, top1, t, m

    def training_step(self, batch: dict[str, Any], batch_idx: int) -> torch.Tensor | None:
        out = self.contrastive_loss(batch)
        if out is None:
            return None  # nothing to contrast: Lightning skips the step
        loss, top1, _, _ = out
        bs = len(batch["text"])
        self.log("train/loss", loss, prog_bar=True, batch_size=bs)
        self.log("train/top1", top1, batch_size=bs)
        self.log("train/logit_scale", self.logit_scale.detach().exp(), batch_size=bs)
        return loss

    def validation_step(self, batch: dict[str, Any], batch_idx: int) -> None:
        out = self.contrastive_loss(batch)
        if out is None:
            return
        loss, top1, t, m = out
        bs = len(batch["text"])
        self.log("val/loss", loss, prog_bar=True, batch_size=bs, sync_dist=True)
        self.log("val/top1", top1, batch_size=bs, sync_dist=True)
        self.val_r_precision.update(t.detach().float(), m.detach().float())

    def on_validation_epoch_end(self) -> None:
        # R-precision over the whole validation set in batches of 32 (needs ≥ 32 captioned clips)
        seen = self.val_r_precision.text_emb
        count = sum(len(x) for x in seen) if isinstance(seen, list) else len(seen)
        total = self.all_gather(torch.tensor(count, device=self.device)).sum() if self.trainer.world_size > 1 else count
        if int(total) >= self.val_r_precision.batch_size:
            for k, value in enumerate(self.val_r_precision.compute(), start=1):
                self.log(f"val/r_precision_top{k}", value.float(), sync_dist=False, rank_zero_only=False)
        self.val_r_precision.reset()

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.AdamW(self.parameters(), lr=self.hparams.lr, weight_decay=self.hparams.weight_decay)
