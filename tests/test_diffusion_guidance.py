"""sceneadapt.diffusion.guidance: text CFG, dual CFG, one batched call per step == separate calls."""

from __future__ import annotations

import math

import pytest
import torch

from sceneadapt.backbones import MDM
from sceneadapt.diffusion import Guidance, GuidedDenoiser, combine_guidance, stack_conditions
from sceneadapt.errors import InputError

torch.set_num_threads(2)
B, T, D = 3, 9, 16


class SceneMDM(torch.nn.Module):
    """A tiny MDM plus a hook after each block's self-attention that adds a scene feature from a
    per-call context, the way the scene adapters attach (the backbone's signature never changes)."""

    def __init__(self):
        super().__init__()
        torch.manual_seed(0)
        self.mdm = MDM(text_dim=D, latent_dim=32, num_layers=2, num_heads=4, ff_size=64, dropout=0.0).eval()
        self.scene_proj = torch.nn.Linear(5, 32)
        self.ctx: dict = {}
        for layer in self.mdm.seqTransEncoder.layers:
            layer.self_attn.register_forward_hook(self._hook)

    def _hook(self, mod, args, out):
        a = out[0]  # (1 + T, N, d)
        s = self.scene_proj(self.ctx["scene"]) * self.ctx["has_scene"][:, None].float()  # (N, d)
        a = torch.cat([a[:1], a[1:] + s[None]], dim=0)  # motion frames only
        return (a, *out[1:])

    def model_fn(self, x, t, c):
        self.ctx = {"scene": c["scene"], "has_scene": c["has_scene"]}
        try:
            return self.mdm(x, t, c["text_emb"], c["pad_mask"], uncond=c["uncond"])
        finally:
            self.ctx = {}


def data(seed=1):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(B, T, 263, generator=g)
    t = torch.randint(0, 1000, (B,), generator=g)
    text = torch.randn(B, D, generator=g)
    scene = torch.randn(B, 5, generator=g)
    pad = torch.zeros(B, T, dtype=torch.bool)
    pad[2, 6:] = True
    return x, t, text, scene, pad


def term(text, scene, pad, *, use_text: bool, use_scene: bool):
    return {
        "text_emb": text,
        "uncond": torch.full((B,), not use_text),
        "scene": scene,
        "has_scene": torch.full((B,), use_scene),
        "pad_mask": pad,
    }


@torch.no_grad()
def test_text_cfg_scale_one_equals_conditional():
    m = SceneMDM()
    x, t, text, scene, pad = data()
    cond = stack_conditions([term(text, scene, pad, use_text=False, use_scene=False),
                             term(text, scene, pad, use_text=True, use_scene=False)])
    guided = GuidedDenoiser(m.model_fn, Guidance.text(1.0))(x, t, cond)
    plain = m.model_fn(x, t, term(text, scene, pad, use_text=True, use_scene=False))
    torch.testing.assert_close(guided, plain, rtol=1e-5, atol=1e-5)


@torch.no_grad()
def test_batched_two_term_call_equals_separate_calls():
    m = SceneMDM()
    x, t, text, scene, pad = data()
    null = term(text, scene, pad, use_text=False, use_scene=False)
    cond_t = term(text, scene, pad, use_text=True, use_scene=False)
    calls = []
    fn = lambda x_, t_, c_: calls.append(x_.shape[0]) or m.model_fn(x_, t_, c_)  # noqa: E731
    guided = GuidedDenoiser(fn, Guidance.text(2.5))(x, t, stack_conditions([null, cond_t]))
    d0, d1 = m.model_fn(x, t, null), m.model_fn(x, t, cond_t)
    torch.testing.assert_close(guided, d0 + 2.5 * (d1 - d0), rtol=1e-5, atol=1e-5)
    assert calls == [2 * B]  # one backbone call per step


@torch.no_grad()
def test_batched_three_term_dual_cfg_equals_separate_calls():
    m = SceneMDM()
    x, t, text, scene, pad = data()
    terms = [term(text, scene, pad, use_text=False, use_scene=False),  # D(∅, ∅)
             term(text, scene, pad, use_text=True, use_scene=False),   # D(T, ∅)
             term(text, scene, pad, use_text=False, use_scene=True)]   # D(∅, S)
    calls = []
    fn = lambda x_, t_, c_: calls.append(x_.shape[0]) or m.model_fn(x_, t_, c_)  # noqa: E731
    guided = GuidedDenoiser(fn, Guidance.dual(w_t=2.5, w_s=0.5))(x, t, stack_conditions(terms))
    d00, dt0, d0s = (m.model_fn(x, t, c) for c in terms)
    torch.testing.assert_close(guided, d00 + 2.5 * (dt0 - d00) + 0.5 * (d0s - d00), rtol=1e-5, atol=1e-5)
    assert calls == [3 * B]
    assert not torch.allclose(d0s, d00, atol=1e-4)  # the scene term really differs


@torch.no_grad()
def test_dual_cfg_with_zero_scene_weight_equals_text_cfg():
    m = SceneMDM()
    x, t, text, scene, pad = data()
    terms = [term(text, scene, pad, use_text=False, use_scene=False),
             term(text, scene, pad, use_text=True, use_scene=False),
             term(text, scene, pad, use_text=False, use_scene=True)]
    dual = GuidedDenoiser(m.model_fn, Guidance.dual(2.5, 0.0))(x, t, stack_conditions(terms))
    text_only = GuidedDenoiser(m.model_fn, Guidance.text(2.5))(x, t, stack_conditions(terms[:2]))
    torch.testing.assert_close(dual, text_only, rtol=1e-5, atol=1e-5)


def test_combine_per_sample_weights_and_conditional():
    pred = torch.arange(2 * B * 2, dtype=torch.float32).reshape(2 * B, 1, 2)
    w = torch.tensor([0.0, 1.0, 2.0])
    out = combine_guidance(pred, Guidance.text(w))
    base, cond = pred[:B], pred[B:]
    torch.testing.assert_close(out, base + w[:, None, None] * (cond - base))
    single = GuidedDenoiser(lambda x, t, c: x * 2, Guidance.conditional())
    assert torch.equal(single(torch.ones(2, 3, 4), torch.zeros(2, dtype=torch.long)), torch.full((2, 3, 4), 2.0))


def test_stack_conditions():
    a = {"e": torch.zeros(2, 3), "flag": "x", "none": None}
    b = {"e": torch.ones(2, 3), "flag": "x", "none": None}
    s = stack_conditions([a, b])
    assert s["e"].shape == (4, 3) and s["e"][2:].eq(1).all() and s["flag"] == "x" and s["none"] is None
    with pytest.raises(InputError, match="term 1 has condition keys"):
        stack_conditions([a, {"e": torch.ones(2, 3)}])
    with pytest.raises(InputError, match="'flag' differs across terms"):
        stack_conditions([a, {**b, "flag": "y"}])


@pytest.mark.parametrize("bad", [-0.5, math.nan, math.inf, torch.tensor([1.0, math.nan]), torch.tensor([-1.0])])
def test_bad_weights(bad):
    with pytest.raises(InputError, match=r"guidance: w_s must be a finite number >= 0, got"):
        Guidance.dual(2.5, bad)
    with pytest.raises(InputError, match=r"guidance: w_t must be a finite number >= 0, got"):
        Guidance.dual(bad, 0.5)
    with pytest.raises(ValueError, match="w_t"):  # InputError is a ValueError
        Guidance.text(bad)


def test_bad_term_layout():
    with pytest.raises(InputError, match=r"stacked condition 'text_emb' has batch 3, expected 2 terms x 3 = 6"):
        GuidedDenoiser(lambda x, t, c: x, Guidance.text(2.0))(torch.zeros(3, 4, 2), torch.zeros(3, dtype=torch.long),
                                                             {"text_emb": torch.zeros(3, 8)})
    with pytest.raises(InputError, match="per-sample weight of term 'text' has 2 entries for a batch of 3"):
        combine_guidance(torch.zeros(6, 2), Guidance.text(torch.tensor([1.0, 2.0])))
    with pytest.raises(InputError, match="one weight per term"):
        Guidance(("null", "text"), ())
    with pytest.raises(InputError, match="not a multiple of 3 terms"):
        combine_guidance(torch.zeros(4, 2), Guidance.dual(1.0, 1.0))


@torch.no_grad()
def test_dual_cfg_through_injected_adapters_one_call_equals_three():
    """The stage-2 flow: MDM + CaKey + SceneCo hooks, ``handle.conditions`` entered once around the
    single batched (3B) backbone call with the stacked scene tokens and ``has_scene`` flags."""
    from sceneadapt.adapters import CaKeyConfig, SceneCoConfig, inject

    torch.manual_seed(0)
    mdm = MDM(text_dim=D, latent_dim=32, num_layers=2, num_heads=4, ff_size=64, dropout=0.0).eval()
    handle = inject(mdm, mdm.backbone_spec(), {"cakey": CaKeyConfig(), "sceneco": SceneCoConfig(scene_dim=8, num_patches=4)})
    for p in handle.trainable_parameters():  # leave the zero-initialised identity
        p.add_(0.3 * torch.randn_like(p))
    handle.eval()
    x, t, text, _, pad = data()
    scene = torch.randn(B, 4, 8)  # encoded once per sample, before the sampling loop
    no_keys = {"keyframes": torch.zeros(B, T, 263), "key_mask": torch.zeros(B, T, dtype=torch.bool)}

    def term(use_text, use_scene):
        return {"text_emb": text, "uncond": torch.full((B,), not use_text), "pad_mask": pad,
                "scene": scene, "has_scene": torch.full((B,), use_scene), **no_keys}

    def model_fn(x_, t_, c):
        with handle.conditions(t=t_, keyframes=c["keyframes"], key_mask=c["key_mask"], pad_mask=c["pad_mask"],
                               scene=c["scene"], has_scene=c["has_scene"]):
            return mdm(x_, t_, c["text_emb"], c["pad_mask"], uncond=c["uncond"])

    terms = [term(False, False), term(True, False), term(False, True)]
    guided = GuidedDenoiser(model_fn, Guidance.dual(2.5, 0.7))(x, t, stack_conditions(terms))
    d00, dt0, d0s = (model_fn(x, t, c) for c in terms)
    torch.testing.assert_close(guided, d00 + 2.5 * (dt0 - d00) + 0.7 * (d0s - d00), rtol=1e-5, atol=1e-5)
    assert not torch.allclose(d0s, d00, atol=1e-4)
