"""Per-call work saved in sampling, each against the direct computation:
CaKey's keyframe projection and time path reused inside ``handle.static_cache`` (the first Linear split
into its column blocks), SceneCo's shared null-scene factors, and a stacked guidance batch evaluated in
row chunks. Training (autograd on) keeps the direct form, so its outputs and gradients do not change."""

from __future__ import annotations

import copy
import itertools

import pytest
import torch
from test_cakey import ctx_and_h, perturbed
from test_sceneco import DS, perturb, scene

from sceneadapt.adapters import AdapterContext, BackboneSpec, CaKeyConfig, SceneCoAdapter, SceneCoConfig, TokenLayout
from sceneadapt.adapters.base import STATIC_SLOTS_PER_KEY
from sceneadapt.diffusion import Guidance, GuidedDenoiser, stack_conditions

torch.set_num_threads(1)

CAKEY_ROWS = list(itertools.product([True, False], [True, False], ["mlp", "linear"]))


def static_ctx(ctx: AdapterContext, store: dict, run_t: torch.Tensor | None) -> AdapterContext:
    out = AdapterContext(t=ctx.t, keyframes=ctx.keyframes, key_mask=ctx.key_mask)
    out._static, out._static_timesteps = store, run_t
    return out


@pytest.mark.parametrize("adaptive, time_embedding, modulator", CAKEY_ROWS)
def test_cakey_split_first_linear_equals_the_direct_layer(adaptive, time_embedding, modulator):
    cfg = CaKeyConfig(adaptive=adaptive, time_embedding=time_embedding, modulator=modulator)
    layer = perturbed(cfg)
    ctx, h, lay = ctx_and_h()
    run_t = torch.tensor([999, 500, 250, 3, 0])
    with torch.inference_mode():
        direct = layer(h, ctx, lay)
        store: dict = {}
        # declared run (t in the table), a call whose t is not in it, no declared run at all
        for run, t in ((run_t, ctx.t), (run_t, torch.tensor([7, 7])), (None, ctx.t)):
            c = static_ctx(ctx, store, run)
            c.t = t
            ref = layer(h, AdapterContext(t=t, keyframes=ctx.keyframes, key_mask=ctx.key_mask), lay)
            for _ in range(2):  # the second call reuses what the first stored
                torch.testing.assert_close(layer(h, c, lay), ref, rtol=1e-5, atol=5e-6)
        torch.testing.assert_close(layer(h, static_ctx(ctx, store, run_t), lay), direct, rtol=1e-5, atol=5e-6)


def test_cakey_tabulates_time_once_per_run_and_recomputes_after_a_weight_change():
    layer = perturbed(CaKeyConfig())
    ctx, h, lay = ctx_and_h()
    calls = [0]
    real = layer._time_rows
    layer._time_rows = lambda t, dtype: (calls.__setitem__(0, calls[0] + 1), real(t, dtype))[1]
    run_t = torch.tensor([999, 500, 3])
    store: dict = {}
    with torch.no_grad():
        for t in (999, 500, 3, 500):
            c = static_ctx(ctx, store, run_t)
            c.t = torch.tensor([t, t])
            layer(h, c, lay)
        assert calls[0] == 1  # one table for the whole run
        layer.modulator[0].weight.mul_(1.5)  # weights changed in place: a stale table must not be used
        c = static_ctx(ctx, store, run_t)
        out = layer(h, c, lay)
        assert calls[0] == 2
        torch.testing.assert_close(out, layer(h, ctx, lay), rtol=1e-5, atol=5e-6)


def test_cakey_training_inside_a_static_scope_keeps_the_direct_outputs_and_gradients():
    layer = perturbed(CaKeyConfig())
    twin = copy.deepcopy(layer)
    ctx, h, lay = ctx_and_h()
    out = layer(h, static_ctx(ctx, {}, torch.tensor([3, 500])), lay)  # autograd on: not static
    ref = twin(h, ctx, lay)
    assert torch.equal(out, ref)
    out.square().sum().backward()
    ref.square().sum().backward()
    for p, q in zip(layer.parameters(), twin.parameters()):
        assert torch.equal(p.grad, q.grad)


def test_static_values_are_kept_per_condition_set_and_bounded():
    ctx = AdapterContext()
    ctx._static = {}
    with torch.no_grad():
        a, b = torch.ones(2), torch.zeros(2)
        n = [0]

        def compute(v):
            n[0] += 1
            return v * 2

        for src in (a, b, a, b):  # two chunks of one run alternate: each keeps its own value
            torch.testing.assert_close(ctx.static("k", (src,), lambda s=src: compute(s)), src * 2)
        assert n[0] == 2
        fresh = [torch.full((1,), float(i)) for i in range(STATIC_SLOTS_PER_KEY + 4)]
        for f in fresh:
            ctx.static("k", (f,), lambda f=f: f)
        assert len(ctx._static["k"]) == STATIC_SLOTS_PER_KEY


def test_sceneco_shares_the_null_scene_factors_when_no_row_has_a_scene():
    spec = BackboneSpec(blocks="b.*", hook="attn", layout="batch_first", prefix_tokens=1, width=32)
    layer = SceneCoAdapter(SceneCoConfig(scene_dim=DS, num_patches=8, heads=2), spec, 0)  # 2·8 <= 32: folded
    perturb(layer, scale=0.3)
    h = torch.randn(3, 6, 32, generator=torch.Generator().manual_seed(0))
    lay = TokenLayout(1, 5, 0)
    with torch.no_grad():
        for s, has in ((scene()[:, :8], torch.zeros(3, dtype=torch.bool)), (None, None)):
            direct = layer(h, AdapterContext(scene=s, has_scene=has), lay)
            ctx = AdapterContext(scene=s, has_scene=has)
            ctx._static = {}
            for _ in range(2):
                torch.testing.assert_close(layer(h, ctx, lay), direct, rtol=1e-5, atol=1e-6)
            (slot,), = [v.values() for v in ctx._static.values()]
            assert slot[2][0].shape[0] == 1  # one set of factors for all three rows


def _tiny_fn(calls: list):
    w = torch.randn(5, 5, generator=torch.Generator().manual_seed(0))

    def model_fn(x, t, c):
        calls.append(x.shape[0])
        scale = torch.where(c["uncond"], 0.5, 1.0)[:, None, None] + c["has_scene"].float()[:, None, None]
        return (x @ w) * scale + c["text"][:, None, :] + t[:, None, None] * 1e-3

    return model_fn


def test_guided_denoiser_in_row_chunks_equals_one_call_and_never_straddles_terms():
    B, T = 5, 4
    g = torch.Generator().manual_seed(1)
    text = torch.randn(B, 5, generator=g)
    yes = torch.ones(B, dtype=torch.bool)
    cond = stack_conditions([{"text": text, "uncond": u, "has_scene": s, "pad_mask": None}
                             for u, s in ((yes, ~yes), (~yes, ~yes), (yes, yes))])
    x, t = torch.randn(B, T, 5, generator=g), torch.full((B,), 7)
    one, chunked = [], []
    ref = GuidedDenoiser(_tiny_fn(one), Guidance.dual(2.0, 1.5), tokens_per_call=10**6)(x, t, cond)
    den = GuidedDenoiser(_tiny_fn(chunked), Guidance.dual(2.0, 1.5), tokens_per_call=2 * T)
    out = den(x, t, cond)
    torch.testing.assert_close(out, ref, rtol=1e-6, atol=1e-6)
    assert one == [3 * B] and chunked == [2, 2, 1] * 3  # 2 rows per call, chunks inside each term
    pieces = den._pieces[3][2]
    den(x, t, cond)
    assert den._pieces[3][2] is pieces  # the same condition slices at every step (static cache keys)
    plain = GuidedDenoiser(_tiny_fn([]), Guidance.conditional(), tokens_per_call=T)
    c1 = {k: v[:B] if isinstance(v, torch.Tensor) else v for k, v in cond.items()}
    torch.testing.assert_close(plain(x, t, c1), GuidedDenoiser(_tiny_fn([]), Guidance.conditional())(x, t, c1))
