"""MDM: the text-to-motion diffusion transformer of Tevet et al. (ICLR 2023), the paper's Stage 0.

One token per frame plus one condition token in front, through a plain post-norm
``nn.TransformerEncoder`` (docs/facts.md §2.1)::

    token 0      = embed_text(mask_cond(text_emb)) + embed_timestep(t)       ("emb_policy = add")
    tokens 1..T  = input_process(x_t[:, i])                                   Linear 263 -> d
    xseq         = sequence_pos_encoder(cat(token 0, tokens))                 sinusoidal PE, added
    out          = output_process(seqTransEncoder(xseq)[1:])                  Linear d -> 263, x0

The network predicts the clean motion ``x0`` (MDM's ``predict_xstart=True``), not the noise.

Layout. The interface is batch-first (``(B, T, 263)``); inside, tokens are sequence-first
``(1 + T, B, d)`` as in MDM, so the blocks are ``seqTransEncoder.layers.*`` and the output of each
block's ``self_attn`` is the attention output before the residual: the spot where the adapters hook
(:meth:`MDM.backbone_spec`).

Fused fast path. PyTorch's ``TransformerEncoderLayer`` has an inference fast path
(``torch._transformer_encoder_layer_fwd``) that never calls ``self_attn`` as a module, so forward
hooks there would silently not fire. It is only taken for ``batch_first=True`` layers, so the
sequence-first layers here never take it, in train, eval, ``no_grad`` and ``inference_mode`` alike;
``enable_nested_tensor=False`` also keeps the encoder from packing padded batches into
NestedTensors (which hooks must never see).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from sceneadapt.backbones.conditioning import null_text
from sceneadapt.backbones.spec import BackboneSpec
from sceneadapt.config import Config
from sceneadapt.errors import InputError


def sinusoidal_table(max_len: int, dim: int) -> Tensor:
    """``(max_len, dim)`` table: ``pe[p, 2i] = sin(p / 10000^(2i/d))``, ``pe[p, 2i+1] = cos(...)``.

    Computed in float32 in the same order of operations as MDM's ``PositionalEncoding``, so the table
    equals the ``sequence_pos_encoder.pe`` saved in MDM's checkpoints (a float64 table differs from it
    by up to 6e-5 at the diffusion step rows, enough to shift an imported model's outputs).
    """
    position = torch.arange(max_len, dtype=torch.float32)[:, None]
    div_term = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    pe = torch.zeros(max_len, dim)
    pe[:, 0::2] = torch.sin(position * div_term)
    pe[:, 1::2] = torch.cos(position * div_term)
    return pe


class PositionalEncoding(nn.Module):
    """Adds the sinusoidal table to sequence-first tokens ``(L, B, d)``, then dropout (MDM's PE)."""

    def __init__(self, d_model: int, dropout: float = 0.1, max_len: int = 5000):
        super().__init__()
        self.dropout = nn.Dropout(p=dropout)
        # not persistent: it is a function of (max_len, d), so checkpoints need not carry it
        self.register_buffer("pe", sinusoidal_table(max_len, d_model), persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        return self.dropout(x + self.pe[: x.shape[0], None, :].to(x.dtype))


class TimestepEmbedder(nn.Module):
    """``t (B,) -> (B, d)``: the PE row ``pe[t]`` -> Linear -> SiLU -> Linear (MDM's TimestepEmbedder)."""

    def __init__(self, latent_dim: int, sequence_pos_encoder: PositionalEncoding):
        super().__init__()
        self.sequence_pos_encoder = sequence_pos_encoder  # shares the one PE table
        self.time_embed = nn.Sequential(
            nn.Linear(latent_dim, latent_dim), nn.SiLU(), nn.Linear(latent_dim, latent_dim)
        )

    def forward(self, t: Tensor) -> Tensor:
        return self.time_embed(self.sequence_pos_encoder.pe[t])


@dataclass(frozen=True)
class MDMConfig(Config):
    """The MDM transformer (MDM's defaults, docs/facts.md §2.1: 512, 8, 4, 1024, 0.1, "gelu").

    - ``latent_dim``, ``num_layers``, ``num_heads``, ``ff_size``, ``dropout``, ``activation``: the encoder
    - ``cond_mask_prob``: per-sample probability of zeroing the text embedding in training
      (classifier-free guidance dropout; MDM: 0.1)
    - ``max_len``: rows of the sinusoidal table; bounds both ``1 + T`` and the diffusion steps

    The feature width and the text width are not here: they follow the data (263 HumanML3D features)
    and the text encoder.
    """

    latent_dim: int = 512
    num_layers: int = 8
    num_heads: int = 4
    ff_size: int = 1024
    dropout: float = 0.1
    activation: str = "gelu"
    cond_mask_prob: float = 0.1
    max_len: int = 5000

    def __post_init__(self) -> None:
        if not 0.0 <= self.cond_mask_prob < 1.0:
            raise ValueError(f"MDM: cond_mask_prob must be in [0, 1), got {self.cond_mask_prob}")
        if min(self.latent_dim, self.num_layers, self.num_heads, self.ff_size, self.max_len) < 1:
            raise ValueError("MDM: latent_dim, num_layers, num_heads, ff_size and max_len must be >= 1")
        if self.latent_dim % self.num_heads:
            raise ValueError(f"MDM: latent_dim {self.latent_dim} is not divisible by num_heads {self.num_heads}")


class MDM(nn.Module):
    """MDM transformer encoder denoiser, predicting ``x0``.

    Args:
        config: the network (:class:`MDMConfig`; None: MDM's); keyword ``fields`` of it replace its
            values (``MDM(latent_dim=32, num_layers=2)``).
        nfeats: per-frame feature width (263 for HumanML3D).
        text_dim: width of the text encoder's embedding (512 CLIP ViT-B/32, 384 MiniLM).
    """

    def __init__(self, config: MDMConfig | None = None, *, nfeats: int = 263, text_dim: int = 512, **fields):
        super().__init__()
        config = dataclasses.replace(config or MDMConfig(), **fields)
        self.config = config
        latent_dim, num_layers, num_heads = config.latent_dim, config.num_layers, config.num_heads
        ff_size, dropout, activation, max_len = config.ff_size, config.dropout, config.activation, config.max_len
        self.nfeats, self.text_dim, self.latent_dim = nfeats, text_dim, latent_dim
        self.num_layers, self.num_heads, self.max_len = num_layers, num_heads, max_len
        self.cond_mask_prob = config.cond_mask_prob

        self.input_process = nn.Linear(nfeats, latent_dim)
        self.sequence_pos_encoder = PositionalEncoding(latent_dim, dropout, max_len)
        self.embed_timestep = TimestepEmbedder(latent_dim, self.sequence_pos_encoder)
        self.embed_text = nn.Linear(text_dim, latent_dim)
        layer = nn.TransformerEncoderLayer(
            d_model=latent_dim,
            nhead=num_heads,
            dim_feedforward=ff_size,
            dropout=dropout,
            activation=activation,
            batch_first=False,  # sequence-first: never the fused path that skips hooks (module doc)
            norm_first=False,  # post-norm, as MDM
        )
        self.seqTransEncoder = nn.TransformerEncoder(layer, num_layers=num_layers, enable_nested_tensor=False)
        self.output_process = nn.Linear(latent_dim, nfeats)

    def backbone_spec(self) -> BackboneSpec:
        """Where adapters attach: after each block's self-attention, one prefix (text+time) token."""
        return BackboneSpec(
            blocks="seqTransEncoder.layers.*",
            hook="self_attn",
            layout="seq_first",
            prefix_tokens=1,
            width=self.latent_dim,
            num_blocks=self.num_layers,
        )

    def mask_cond(self, text_emb: Tensor, uncond: bool | Tensor = False) -> Tensor:
        """Zero the text embedding ``(B, D)`` where ``uncond`` is set, and, in training, per sample with
        probability ``cond_mask_prob`` (MDM's ``mask_cond``; the zero vector is the null text)."""
        return null_text(text_emb, uncond, training=self.training, drop_prob=self.cond_mask_prob)

    def forward(
        self,
        x_t: Tensor,
        t: Tensor,
        text_emb: Tensor,
        pad_mask: Tensor | None = None,
        uncond: bool | Tensor = False,
    ) -> Tensor:
        """Predict the clean motion.

        Args:
            x_t: ``(B, T, nfeats)`` noisy normalised motion.
            t: ``(B,)`` integer diffusion timesteps.
            text_emb: ``(B, text_dim)`` text embeddings (zeros = the null text).
            pad_mask: ``(B, T)`` bool, True = padded frame, which no token attends to; ``None``
                attends to every frame (the original MDM without ``--mask_frames``).
            uncond: True, or a ``(B,)`` bool tensor, to use the null text for all / some samples.

        Returns:
            ``(B, T, nfeats)`` predicted ``x0``.
        """
        self._check_inputs(x_t, t, text_emb, pad_mask, uncond)
        B, T, _ = x_t.shape
        emb = self.embed_text(self.mask_cond(text_emb, uncond)) + self.embed_timestep(t)  # (B, d)
        x = self.input_process(x_t).transpose(0, 1)  # (T, B, d)
        # cat makes the sequence-first tokens contiguous: a transposed view sends the first block's
        # in-projection down matmul's broadcast-weight bmm path (3x slower under bf16 autocast in
        # inference mode, measured)
        xseq = torch.cat([emb[None], x], dim=0)  # (1 + T, B, d)
        xseq = self.sequence_pos_encoder(xseq)
        key_padding_mask = None
        if pad_mask is not None:  # token 0 is never padded
            key_padding_mask = torch.cat([pad_mask.new_zeros(B, 1), pad_mask], dim=1)
        out = self.seqTransEncoder(xseq, src_key_padding_mask=key_padding_mask)[1:]  # (T, B, d)
        return self.output_process(out).transpose(0, 1)  # (B, T, nfeats)

    def _check_inputs(
        self, x_t: Tensor, t: Tensor, text_emb: Tensor, pad_mask: Tensor | None, uncond: bool | Tensor
    ) -> None:
        where = "MDM.forward"
        if x_t.ndim != 3 or x_t.shape[-1] != self.nfeats:
            raise InputError(where, f"x_t must be (B, T, {self.nfeats}), got {tuple(x_t.shape)}")
        B, T = x_t.shape[:2]
        if 1 + T > self.max_len:
            raise InputError(where, f"{T} frames exceed max_len - 1 = {self.max_len - 1}")
        if t.shape != (B,) or t.dtype.is_floating_point:
            raise InputError(where, f"t must be an integer tensor of shape ({B},), got {t.dtype} {tuple(t.shape)}")
        if text_emb.shape != (B, self.text_dim):
            raise InputError(where, f"text_emb must be ({B}, {self.text_dim}), got {tuple(text_emb.shape)}")
        if pad_mask is not None and (pad_mask.shape != (B, T) or pad_mask.dtype != torch.bool):
            raise InputError(where, f"pad_mask must be bool ({B}, {T}), got {pad_mask.dtype} {tuple(pad_mask.shape)}")
        if isinstance(uncond, Tensor) and uncond.numel() != B:
            raise InputError(where, f"uncond must be a bool or a ({B},) tensor, got shape {tuple(uncond.shape)}")
