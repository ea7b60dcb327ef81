"""sceneadapt.backbones.MDM: shapes, padding mask, cond_mask_prob, spec, hooks in every mode, bad input."""

from __future__ import annotations

import fnmatch

import pytest
import torch

from sceneadapt.backbones import MDM, BackboneSpec
from sceneadapt.errors import InputError

torch.set_num_threads(2)


def tiny(**kw) -> MDM:
    args = dict(text_dim=16, latent_dim=32, num_layers=2, num_heads=4, ff_size=64, dropout=0.0)
    args.update(kw)
    torch.manual_seed(0)
    return MDM(**args)


def inputs(B=3, T=10, text_dim=16, seed=1):
    g = torch.Generator().manual_seed(seed)
    return (
        torch.randn(B, T, 263, generator=g),
        torch.randint(0, 1000, (B,), generator=g),
        torch.randn(B, text_dim, generator=g),
    )


def test_shapes_and_default_sizes():
    m = tiny().eval()
    x, t, c = inputs()
    assert m(x, t, c).shape == (3, 10, 263)
    full = MDM()  # MDM's defaults (docs/facts.md §2.1)
    layer = full.seqTransEncoder.layers[0]
    assert len(full.seqTransEncoder.layers) == 8 and full.latent_dim == 512
    assert layer.self_attn.num_heads == 4 and layer.linear1.out_features == 1024
    assert layer.norm_first is False and layer.activation_relu_or_gelu == 2  # post-norm, GELU
    assert full.embed_text.in_features == 512 and MDM(text_dim=384).embed_text.in_features == 384
    assert full.cond_mask_prob == 0.1


def test_padded_frames_do_not_affect_unpadded_outputs():
    m = tiny().eval()
    x, t, c = inputs(B=2, T=12)
    pad = torch.zeros(2, 12, dtype=torch.bool)
    pad[0, 7:] = True
    pad[1, 10:] = True
    x2 = x.clone()
    x2[pad] = torch.randn(int(pad.sum()), 263) * 10
    with torch.no_grad():
        y1, y2 = m(x, t, c, pad_mask=pad), m(x2, t, c, pad_mask=pad)
        n1, n2 = m(x, t, c), m(x2, t, c)  # no mask: padded frames are attended to (original MDM)
    torch.testing.assert_close(y1[~pad], y2[~pad], rtol=1e-5, atol=1e-5)
    assert not torch.allclose(n1[~pad], n2[~pad], atol=1e-3)


def test_cond_mask_prob_zeroes_text_per_sample():
    m = tiny(cond_mask_prob=0.5).train()
    emb = torch.ones(4000, 16)
    torch.manual_seed(3)
    masked = m.mask_cond(emb)
    dropped = (masked == 0).all(dim=1)
    kept = (masked == 1).all(dim=1)
    assert bool((dropped | kept).all())  # whole samples, not elements
    assert 0.45 < dropped.float().mean().item() < 0.55
    m.eval()
    assert torch.equal(m.mask_cond(emb[:5]), emb[:5])  # no random drop in eval
    per_sample = m.mask_cond(emb[:3], torch.tensor([True, False, True]))
    assert per_sample[[0, 2]].abs().sum() == 0 and torch.equal(per_sample[1], emb[1])
    assert m.mask_cond(emb[:3], True).abs().sum() == 0


def test_uncond_equals_zero_text():
    m = tiny().eval()
    x, t, c = inputs()
    with torch.no_grad():
        torch.testing.assert_close(m(x, t, c, uncond=True), m(x, t, torch.zeros_like(c)))
        mixed = m(x, t, c, uncond=torch.tensor([False, True, False]))
        torch.testing.assert_close(mixed[1], m(x, t, torch.zeros_like(c))[1])
        torch.testing.assert_close(mixed[0], m(x, t, c)[0])
    assert not torch.allclose(m(x, t, c), m(x, t, c, uncond=True))


def test_backbone_spec_matches_blocks_and_hook():
    m = tiny(num_layers=3)
    spec = m.backbone_spec()
    assert spec == BackboneSpec(
        blocks="seqTransEncoder.layers.*", hook="self_attn", layout="seq_first", prefix_tokens=1, width=32, num_blocks=3
    )
    names = [n for n, _ in m.named_modules() if fnmatch.fnmatch(n, spec.blocks) and n.count(".") == 2]
    assert names == [f"seqTransEncoder.layers.{i}" for i in range(3)]
    assert all(hasattr(m.get_submodule(n), spec.hook) for n in names)


@pytest.mark.parametrize("mode", ["train", "eval", "no_grad", "inference_mode"])
def test_self_attn_hooks_fire_in_every_mode(mode):
    """The fused encoder fast path would skip ``self_attn``; MDM must never take it."""
    m = tiny(num_layers=2)
    m.train(mode == "train")
    seen = []

    def hook(mod, args, out):
        a = out[0]
        assert not a.is_nested
        seen.append(tuple(a.shape))
        return (a * 1.0, *out[1:])

    handles = [layer.self_attn.register_forward_hook(hook) for layer in m.seqTransEncoder.layers]
    x, t, c = inputs(B=2, T=5)
    pad = torch.tensor([[False] * 5, [False] * 3 + [True] * 2])
    ctx = {"no_grad": torch.no_grad(), "inference_mode": torch.inference_mode()}.get(mode)
    if ctx is None:
        m(x, t, c, pad_mask=pad)
    else:
        with ctx:
            m(x, t, c, pad_mask=pad)
    for h in handles:
        h.remove()
    assert seen == [(6, 2, 32), (6, 2, 32)]  # sequence-first, 1 prefix token + 5 frames


def test_gradients_flow_and_bf16_autocast():
    m = tiny().train()
    x, t, c = inputs()
    m(x, t, c).square().mean().backward()
    assert all(p.grad is not None for p in m.parameters())
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        y = m.eval()(x, t, c)
    assert y.shape == (3, 10, 263) and torch.isfinite(y).all()


def test_bad_input():
    m = tiny()
    x, t, c = inputs()
    with pytest.raises(InputError, match=r"MDM.forward: x_t must be \(B, T, 263\), got \(3, 10, 12\)"):
        m(x[..., :12], t, c)
    with pytest.raises(InputError, match="t must be an integer tensor"):
        m(x, t.float(), c)
    with pytest.raises(InputError, match=r"text_emb must be \(3, 16\)"):
        m(x, t, c[:, :8])
    with pytest.raises(InputError, match="pad_mask must be bool"):
        m(x, t, c, pad_mask=torch.zeros(3, 10))
    with pytest.raises(InputError, match="exceed max_len"):
        tiny(max_len=8)(x, t % 8, c)
    with pytest.raises(ValueError, match="cond_mask_prob"):
        MDM(cond_mask_prob=1.5)
