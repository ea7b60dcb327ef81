"""CaKey (paper eqs. for gamma, beta and CaKey(a, m, x, t); Supp. Table 7 switches) as a layer."""

from __future__ import annotations

import dataclasses
import itertools

import pytest
import torch
from tiny_backbones import call, cond, make_backbone, make_inputs

from sceneadapt.adapters import AdapterContext, BackboneSpec, CaKeyAdapter, CaKeyConfig, TokenLayout, inject
from sceneadapt.adapters.cakey import timestep_sinusoid
from sceneadapt.errors import InputError

torch.set_num_threads(2)
SPEC = BackboneSpec(blocks="b.*", hook="attn", layout="batch_first", prefix_tokens=1, width=16)


def ctx_and_h(B=2, T=9, seed=0):
    g = torch.Generator().manual_seed(seed)
    key = torch.zeros(B, T, dtype=torch.bool)
    key[:, 0] = key[:, -1] = True
    key[1, 4] = True
    ctx = AdapterContext(t=torch.tensor([3, 500]), keyframes=torch.randn(B, T, 263, generator=g), key_mask=key)
    return ctx, torch.randn(B, 1 + T, 16, generator=g), TokenLayout(1, T, 0)


def perturbed(cfg: CaKeyConfig, seed=0) -> CaKeyAdapter:
    torch.manual_seed(seed)
    layer = CaKeyAdapter(cfg, SPEC, 0)
    with torch.no_grad():
        for p in layer.parameters():
            p.add_(0.1 * torch.randn_like(p))
    return layer


SWITCHES = list(itertools.product([True, False], [True, False], [True, False], ["mlp", "linear"]))


@pytest.mark.parametrize("sparse, adaptive, time_embedding, modulator", SWITCHES)
def test_every_ablation_row_is_identity_at_init_and_follows_the_equations(sparse, adaptive, time_embedding, modulator):
    cfg = CaKeyConfig(sparse=sparse, adaptive=adaptive, time_embedding=time_embedding, modulator=modulator)
    ctx, h, lay = ctx_and_h()
    assert torch.equal(CaKeyAdapter(cfg, SPEC, 0)(h, ctx, lay), h)

    layer = perturbed(cfg)
    out = layer(h, ctx, lay)
    a = h[:, 1:]
    B, T, d = a.shape
    # the paper's formula on every motion frame, with m the keyframe mask (all ones when dense)
    te = layer.time_embed(timestep_sinusoid(ctx.t, d))[:, None].expand(B, T, d) if time_embedding else None
    x = torch.where(ctx.key_mask[..., None], ctx.keyframes, 0.0)
    gamma, beta = layer.modulation(x.reshape(-1, 263), None if te is None else te.reshape(-1, d), a.reshape(-1, d))
    a_hat = (gamma * a.reshape(-1, d) + beta).view(B, T, d)
    m = (ctx.key_mask if sparse else torch.ones_like(ctx.key_mask))[..., None].float()
    expect = (1 - m) * a + m * a_hat
    torch.testing.assert_close(out[:, 1:], expect, atol=1e-5, rtol=1e-5)
    assert torch.equal(out[:, :1], h[:, :1])  # prefix token never modulated
    if sparse:
        assert torch.equal(out[:, 1:][~ctx.key_mask], a[~ctx.key_mask])  # non-keyframes bit for bit


def test_inputs_follow_the_switches():
    ctx, h, lay = ctx_and_h()
    full = perturbed(CaKeyConfig())
    base = full(h, ctx, lay)
    h2 = h.clone()
    h2[:, 1:] += 0.5  # the activation changes ...
    ctx_t = dataclasses.replace(ctx, t=torch.tensor([900, 10]))
    no_a = perturbed(CaKeyConfig(adaptive=False))
    no_t = perturbed(CaKeyConfig(time_embedding=False))
    # ... adaptive=False: the modulation (gamma, beta) does not depend on a
    ga, ba = no_a.modulation(ctx.keyframes[:, 0], no_a.time_embed(timestep_sinusoid(ctx.t, 16)), h[:, 1])
    gb, bb = no_a.modulation(ctx.keyframes[:, 0], no_a.time_embed(timestep_sinusoid(ctx.t, 16)), h2[:, 1])
    assert torch.equal(ga, gb) and torch.equal(ba, bb)
    assert not hasattr(no_t, "time_embed")
    assert torch.equal(no_t(h, ctx, lay), no_t(h, ctx_t, lay))  # time_embedding=False ignores t
    assert not torch.equal(full(h, ctx_t, lay), base)  # the full layer uses t
    no_t(h, AdapterContext(keyframes=ctx.keyframes, key_mask=ctx.key_mask), lay)  # and does not need it
    with pytest.raises(InputError, match="needs t="):
        full(h, AdapterContext(keyframes=ctx.keyframes, key_mask=ctx.key_mask), lay)
    with pytest.raises(InputError, match="needs key_mask="):
        full(h, AdapterContext(t=ctx.t), lay)
    with pytest.raises(InputError, match="key_mask marks keyframes but no keyframes= were given"):
        full(h, AdapterContext(t=ctx.t, key_mask=ctx.key_mask), lay)
    no_keys = AdapterContext(t=ctx.t, key_mask=torch.zeros_like(ctx.key_mask))  # text+scene generation
    assert full(h, no_keys, lay) is h
    dense = perturbed(CaKeyConfig(sparse=False))
    zeros = dataclasses.replace(no_keys, keyframes=torch.zeros_like(ctx.keyframes))
    assert torch.equal(dense(h, no_keys, lay), dense(h, zeros, lay))


def test_keyframe_values_only_matter_at_keyframes_and_no_keyframes_is_identity():
    ctx, h, lay = ctx_and_h()
    layer = perturbed(CaKeyConfig())
    noisy = ctx.keyframes.clone()
    noisy[~ctx.key_mask] = 1e3  # garbage at non-keyframes is ignored
    assert torch.equal(layer(h, dataclasses.replace(ctx, keyframes=noisy), lay), layer(h, ctx, lay))
    none = dataclasses.replace(ctx, key_mask=torch.zeros_like(ctx.key_mask))
    assert layer(h, none, lay) is h  # text+scene generation (all-zero mask) costs nothing


def test_only_adapter_parameters_get_gradients_and_bf16_runs():
    model, spec = make_backbone("mdm")
    model.requires_grad_(False)
    inp = make_inputs()
    handle = inject(model, spec, {"cakey": CaKeyConfig()})
    with handle.conditions(**cond(inp)):
        call(model, inp).pow(2).mean().backward()
    assert all(p.grad is None for p in model.parameters())
    # the zero-initialised last layer receives a gradient; the layers before it do not yet (chain rule through zeros)
    assert all(layer.modulator[-1].weight.grad.abs().sum() > 0 for layer in handle.layers["cakey"])
    handle.remove()
    model_bf, spec = make_backbone("mdm")
    model_bf = model_bf.to(torch.bfloat16)
    hb = inject(model_bf, spec, {"cakey": CaKeyConfig()})
    assert all(p.dtype == torch.bfloat16 for p in hb.parameters())
    with torch.no_grad(), hb.conditions(**cond(inp)):
        out = model_bf(inp["x_t"].bfloat16(), inp["t"], inp["text_emb"].bfloat16(), pad_mask=inp["pad_mask"])
    assert out.dtype == torch.bfloat16 and torch.isfinite(out.float()).all()
    hb.remove()


def test_config_validation_and_json_round_trip():
    with pytest.raises(ValueError, match="modulator must be 'mlp' or 'linear'"):
        CaKeyConfig(modulator="attention")
    cfg = CaKeyConfig(sparse=False, modulator="linear")
    assert CaKeyConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown fields"):
        CaKeyConfig.from_dict({**cfg.to_dict(), "gain": 2})


def test_per_call_cache_sees_conditions_changed_in_place():
    model, spec = make_backbone("mdm")
    inp = make_inputs()
    handle = inject(model, spec, {"cakey": CaKeyConfig()})
    for layer in handle.layers["cakey"]:
        with torch.no_grad():
            for p in layer.parameters():
                p.add_(0.1 * torch.randn_like(p))
    key = inp["key_mask"].clone()
    with handle.conditions(**{**cond(inp), "key_mask": key}):
        first = call(model, inp)
        key[:, 1] = True  # a sampler editing its mask in place between two calls
        second = call(model, inp)
    with handle.conditions(**{**cond(inp), "key_mask": key.clone()}):
        fresh = call(model, inp)
    assert not torch.equal(first, second) and torch.equal(second, fresh)
    handle.remove()
