"""Small backbones for the adapter tests (not sceneadapt's MDM, on purpose).

- :class:`EncoderMotionModel`: any ``nn.TransformerEncoder`` denoiser, sequence-first or
  ``batch_first=True``, with one text+time prefix token (what PyTorch's fused fast path applies to).
- :class:`PreNormTransformer`: a hand-written pre-norm, batch-first transformer with *two* prefix
  tokens (text, time) whose attention is a custom module returning a plain tensor: the second, different
  backbone the adapter API must serve through a spec alone.
- :class:`UserDenoiser`: a batch-first ``nn.TransformerEncoder`` denoiser meeting the stages' backbone
  protocol (:mod:`sceneadapt.backbones.protocol`), which recipes name by its class path.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from sceneadapt.backbones import null_text
from sceneadapt.backbones.spec import BackboneSpec, transformer_encoder_spec


def _sinusoid(t: Tensor, dim: int) -> Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32) / half)
    ang = t.float()[:, None] * freqs
    return torch.cat([ang.sin(), ang.cos()], dim=-1)


class EncoderMotionModel(nn.Module):
    def __init__(self, nfeats=263, text_dim=16, width=32, layers=2, heads=4, ff=64, dropout=0.0, batch_first=False, max_len=256):
        super().__init__()
        self.batch_first, self.width, self.layers_n = batch_first, width, layers
        self.inp = nn.Linear(nfeats, width)
        self.text = nn.Linear(text_dim, width)
        self.time = nn.Linear(width, width)
        self.pos = nn.Parameter(torch.randn(max_len, width) * 0.1)
        layer = nn.TransformerEncoderLayer(width, heads, ff, dropout, batch_first=batch_first)
        self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=batch_first)
        self.out = nn.Linear(width, nfeats)

    def spec(self) -> BackboneSpec:
        return transformer_encoder_spec("encoder", self.width, num_blocks=self.layers_n, batch_first=self.batch_first)

    def forward(self, x_t: Tensor, t: Tensor, text_emb: Tensor, pad_mask: Tensor | None = None) -> Tensor:
        B, T, _ = x_t.shape
        tok = self.text(text_emb) + self.time(_sinusoid(t, self.width))
        seq = torch.cat([tok[:, None], self.inp(x_t)], dim=1) + self.pos[: T + 1]  # (B, 1 + T, d)
        kpm = None if pad_mask is None else torch.cat([pad_mask.new_zeros(B, 1), pad_mask], dim=1)
        if self.batch_first:
            h = self.encoder(seq, src_key_padding_mask=kpm)
        else:
            h = self.encoder(seq.transpose(0, 1), src_key_padding_mask=kpm).transpose(0, 1)
        if h.is_nested:  # the fast path returns a NestedTensor for padded batches
            h = h.to_padded_tensor(0.0, (B, T + 1, self.width))
        return self.out(h[:, 1:])


class UserDenoiser(EncoderMotionModel):
    """:class:`EncoderMotionModel`, batch-first, as a stage's backbone: the protocol's attributes, its
    spec, and the null text for ``uncond`` and for a ``cond_mask_prob`` share of training samples."""

    def __init__(self, nfeats: int, text_dim: int, width: int = 32, layers: int = 2, heads: int = 4, ff: int = 64,
                 cond_mask_prob: float = 0.1):
        super().__init__(nfeats=nfeats, text_dim=text_dim, width=width, layers=layers, heads=heads, ff=ff, batch_first=True)
        self.nfeats, self.text_dim, self.latent_dim, self.cond_mask_prob = nfeats, text_dim, width, cond_mask_prob

    def backbone_spec(self) -> BackboneSpec:
        return self.spec()

    def forward(self, x_t: Tensor, t: Tensor, text_emb: Tensor, pad_mask: Tensor | None = None,
                uncond: bool | Tensor = False) -> Tensor:
        text = null_text(text_emb, uncond, training=self.training, drop_prob=self.cond_mask_prob)
        return super().forward(x_t, t, text, pad_mask)


class SelfAttention(nn.Module):
    def __init__(self, width: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(width, 3 * width)
        self.proj = nn.Linear(width, width)

    def forward(self, x: Tensor, key_padding_mask: Tensor | None = None) -> Tensor:
        B, S, d = x.shape
        q, k, v = self.qkv(x).view(B, S, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        mask = None if key_padding_mask is None else ~key_padding_mask[:, None, None, :]
        return self.proj(F.scaled_dot_product_attention(q, k, v, attn_mask=mask).transpose(1, 2).reshape(B, S, d))


class PreNormBlock(nn.Module):
    def __init__(self, width: int, heads: int, ff: int):
        super().__init__()
        self.ln1, self.attn = nn.LayerNorm(width), SelfAttention(width, heads)
        self.ln2, self.mlp = nn.LayerNorm(width), nn.Sequential(nn.Linear(width, ff), nn.GELU(), nn.Linear(ff, width))

    def forward(self, x: Tensor, key_padding_mask: Tensor | None = None) -> Tensor:
        x = x + self.attn(self.ln1(x), key_padding_mask)
        return x + self.mlp(self.ln2(x))


class PreNormTransformer(nn.Module):
    def __init__(self, nfeats=263, text_dim=16, width=48, depth=3, heads=4, ff=96, max_len=256):
        super().__init__()
        self.width, self.depth = width, depth
        self.embed = nn.Linear(nfeats, width)
        self.text_token = nn.Linear(text_dim, width)
        self.time_token = nn.Sequential(nn.Linear(width, width), nn.SiLU())
        self.pos = nn.Parameter(torch.randn(max_len, width) * 0.1)
        self.blocks = nn.ModuleList(PreNormBlock(width, heads, ff) for _ in range(depth))
        self.ln_f = nn.LayerNorm(width)
        self.head = nn.Linear(width, nfeats)

    def spec(self) -> BackboneSpec:
        return BackboneSpec(blocks="blocks.*", hook="attn", layout="batch_first", prefix_tokens=2, width=self.width, num_blocks=self.depth)

    def forward(self, x_t: Tensor, t: Tensor, text_emb: Tensor, pad_mask: Tensor | None = None) -> Tensor:
        B, T, _ = x_t.shape
        pre = torch.stack([self.text_token(text_emb), self.time_token(_sinusoid(t, self.width))], dim=1)
        h = torch.cat([pre, self.embed(x_t)], dim=1) + self.pos[: T + 2]
        kpm = None if pad_mask is None else torch.cat([pad_mask.new_zeros(B, 2), pad_mask], dim=1)
        for blk in self.blocks:
            h = blk(h, kpm)
        return self.head(self.ln_f(h)[:, 2:])


# ---------------------------------------------------------------------------------------------
# shared helpers of the adapter tests
BACKBONES = ("mdm", "prenorm")


def make_backbone(name: str, seed: int = 0, **kw) -> tuple[nn.Module, BackboneSpec]:
    """A small backbone in train mode without dropout, and its spec."""
    from sceneadapt.backbones import MDM

    torch.manual_seed(seed)
    if name == "mdm":
        args = dict(text_dim=16, latent_dim=32, num_layers=2, num_heads=4, ff_size=64, dropout=0.0, cond_mask_prob=0.0)
        args.update(kw)
        m = MDM(**args)
        return m, m.backbone_spec()
    if name == "prenorm":
        m = PreNormTransformer(**kw)
        return m, m.spec()
    if name in ("encoder", "encoder_bf"):
        m = EncoderMotionModel(batch_first=name == "encoder_bf", **kw)
        return m, m.spec()
    raise KeyError(name)


def make_inputs(B: int = 3, T: int = 12, text_dim: int = 16, seed: int = 1, stride: int = 4) -> dict[str, Tensor]:
    """Backbone inputs plus conditions: keyframes every ``stride`` frames and at both ends, the
    last sample padded after frame T - 3."""
    g = torch.Generator().manual_seed(seed)
    key = torch.zeros(B, T, dtype=torch.bool)
    key[:, ::stride] = True
    key[:, -1] = True
    pad = torch.zeros(B, T, dtype=torch.bool)
    pad[-1, T - 3 :] = True
    key[-1, T - 3 :] = False
    key[-1, T - 4] = True
    return dict(
        x_t=torch.randn(B, T, 263, generator=g),
        t=torch.randint(0, 1000, (B,), generator=g),
        text_emb=torch.randn(B, text_dim, generator=g),
        keyframes=torch.randn(B, T, 263, generator=g),
        key_mask=key,
        pad_mask=pad,
    )


def call(model: nn.Module, inp: dict[str, Tensor], pad: bool = True) -> Tensor:
    return model(inp["x_t"], inp["t"], inp["text_emb"], pad_mask=inp["pad_mask"] if pad else None)


def cond(inp: dict[str, Tensor], **extra) -> dict:
    return dict(t=inp["t"], keyframes=inp["keyframes"], key_mask=inp["key_mask"], pad_mask=inp["pad_mask"], **extra)


def state_copy(model: nn.Module) -> dict[str, Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def same_state(a: dict[str, Tensor], b: dict[str, Tensor]) -> bool:
    return list(a) == list(b) and all(torch.equal(a[k], b[k]) for k in a)
