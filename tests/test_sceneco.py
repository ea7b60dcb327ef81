"""SceneCo (paper §Stage 2, Supp. §8.C): identity at init on a Stage 1 model, exact zeros on the text
token and padded frames, null scene, ordering after CaKey, class-token ablation, bad scene input."""

from __future__ import annotations

import pytest
import torch
from tiny_backbones import BACKBONES, call, cond, make_backbone, make_inputs

from sceneadapt.adapters import AdapterContext, BackboneSpec, CaKeyConfig, SceneCoAdapter, SceneCoConfig, TokenLayout, inject
from sceneadapt.errors import InputError
from sceneadapt.scene.vit import VoxelViT

torch.set_num_threads(2)
DS, NP = 24, 64


def scene(B=3, seed=2):
    return torch.randn(B, NP, DS, generator=torch.Generator().manual_seed(seed))


def perturb(module, scale=0.1, seed=0):
    torch.manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(scale * torch.randn_like(p))


def stage1(name):
    """A backbone with trained (here: perturbed) CaKey layers, as Stage 2 receives it."""
    model, spec = make_backbone(name)
    handle = inject(model, spec, {"cakey": CaKeyConfig()})
    perturb(handle.layers["cakey"])
    handle.freeze("cakey")
    return model, spec, handle


@pytest.mark.parametrize("name", BACKBONES)
def test_sceneco_at_init_leaves_the_stage1_model_unchanged(name):
    model, spec, handle = stage1(name)
    inp = make_inputs()
    with handle.conditions(**cond(inp)):
        stage1_out = call(model, inp)
    handle.add("sceneco", SceneCoConfig(scene_dim=DS, num_patches=NP))
    assert handle.kinds == ["cakey", "sceneco"]
    assert {id(p) for p in handle.trainable_parameters()} == {id(p) for p in handle.layers["sceneco"].parameters()}
    for s in (scene(), None):
        with handle.conditions(**cond(inp, scene=s)):
            assert torch.equal(call(model, inp), stage1_out)
    handle.remove()


@pytest.mark.parametrize("name", BACKBONES)
def test_text_token_and_padded_frames_get_exactly_zero(name):
    model, spec, handle = stage1(name)
    handle.add("sceneco", SceneCoConfig(scene_dim=DS, num_patches=NP))
    perturb(handle.layers["sceneco"], scale=0.3)  # a trained SceneCo: its output is far from zero
    inp = make_inputs()
    P = spec.prefix_tokens
    seen = {}

    def probe(m, args, out):
        a = out[0] if isinstance(out, tuple) else out
        seen.setdefault("x", []).append((a.transpose(0, 1) if spec.layout == "seq_first" else a).detach().clone())

    mod = model.get_submodule(spec.blocks.replace("*", "0")).get_submodule(spec.hook)
    hk = mod.register_forward_hook(probe)  # after the dispatch hook: sees CaKey then SceneCo
    with handle.conditions(**cond(inp, scene=scene())):
        call(model, inp)
        with handle.disabled("sceneco"):
            call(model, inp)
    hk.remove()
    with_sc, without = seen["x"]
    diff = with_sc - without  # SceneCo's contribution at the hook
    assert torch.equal(diff[:, :P], torch.zeros_like(diff[:, :P]))  # the text/prefix token: exactly zero
    pad = inp["pad_mask"]
    assert (diff[:, P:][pad] == 0).all() and pad.any()  # padded frames: exactly zero
    assert (diff[:, P:][~pad].abs().sum(-1) > 0).all()  # every real frame is conditioned
    handle.remove()


def test_ordering_is_cakey_then_sceneco():
    model, _, handle = stage1("prenorm")
    handle.add("sceneco", SceneCoConfig(scene_dim=DS, num_patches=NP))
    perturb(handle.layers["sceneco"])
    inp = make_inputs()
    mod = model.blocks[1].attn
    store = []
    # a probe in front of the dispatch hook sees `a`, one behind it sees SceneCo(CaKey(a))
    pre = mod.register_forward_hook(lambda m, a, o: store.append(o.detach().clone()), prepend=True)
    post = mod.register_forward_hook(lambda m, a, o: store.append(o.detach().clone()))
    with handle.conditions(**cond(inp, scene=scene())) as ctx:
        call(model, inp)
    pre.remove(), post.remove()
    lay = TokenLayout(2, inp["x_t"].shape[1], 1)
    manual = handle.layers["sceneco"][1](handle.layers["cakey"][1](store[0], ctx, lay), ctx, lay)
    assert torch.equal(store[1], manual)
    handle.remove()


def test_null_scene_per_sample_and_class_tokens():
    spec = BackboneSpec(blocks="b.*", hook="attn", layout="batch_first", prefix_tokens=1, width=32)
    layer = SceneCoAdapter(SceneCoConfig(scene_dim=DS, num_patches=NP), spec, 0)
    perturb(layer)
    h = torch.randn(3, 6, 32)
    lay = TokenLayout(1, 5, 0)
    s = scene()
    full = layer(h, AdapterContext(scene=s), lay)
    null = layer(h, AdapterContext(scene=None), lay)
    mixed = layer(h, AdapterContext(scene=s, has_scene=torch.tensor([True, False, True])), lay)
    assert torch.equal(mixed[[0, 2]], full[[0, 2]]) and torch.equal(mixed[1], null[1])
    assert not torch.allclose(full[1], null[1])
    assert layer.null_scene.shape == (NP, DS) and layer.null_scene.requires_grad

    vit = VoxelViT(width=DS, depth=1, heads=2)
    grid = (torch.rand(3, 1, 24, 24, 24) > 0.8).float()
    cls_layer = SceneCoAdapter(SceneCoConfig(scene_tokens="class", scene_dim=DS), spec, 0)
    perturb(cls_layer)
    assert cls_layer.null_scene.shape == (1, DS)
    patches, cls = vit(grid)
    out_pair = cls_layer(h, AdapterContext(scene=(patches, cls)), lay)  # picks the class token
    assert torch.equal(out_pair, cls_layer(h, AdapterContext(scene=cls[:, None]), lay))
    assert torch.equal(layer(h, AdapterContext(scene=(patches, cls)), lay)[:, :1], h[:, :1])
    narrow = SceneCoAdapter(SceneCoConfig(scene_dim=DS, num_patches=NP, attn_dim=16, heads=4), spec, 0)
    assert torch.equal(narrow(h, AdapterContext(scene=s), lay), h) and narrow.w_q.out_features == 16


def test_bad_scene_input():
    model, spec, handle = stage1("mdm")
    handle.add("sceneco", SceneCoConfig(scene_dim=DS, num_patches=NP))
    inp = make_inputs()
    with pytest.raises(InputError, match=r"scene: expected scene tokens \(B, 64, 24\) for scene_tokens='patch', got \(3, 8, 24\)"):
        with handle.conditions(**cond(inp, scene=scene()[:, :8])):
            call(model, inp)
    bad = scene()
    bad[0, 0, 0] = float("inf")
    with pytest.raises(InputError, match="scene: scene tokens contain NaN/inf"):
        with handle.conditions(**cond(inp, scene=bad)):
            pass
    with pytest.raises(InputError, match="has_scene: expected a \\(B,\\) bool"):
        with handle.conditions(**cond(inp, scene=scene(), has_scene=torch.ones(3))):
            pass
    with pytest.raises(ValueError, match="scene_tokens must be 'patch' or 'class'"):
        SceneCoConfig(scene_tokens="global")
    handle.remove()


def test_no_text_mask_ablation_conditions_the_prefix_token_but_never_padding():
    spec = BackboneSpec(blocks="b.*", hook="attn", layout="batch_first", prefix_tokens=2, width=32)
    layer = SceneCoAdapter(SceneCoConfig(scene_dim=DS, num_patches=NP, mask_text_token=False), spec, 0)
    perturb(layer)
    h = torch.randn(3, 7, 32)
    pad = torch.zeros(3, 5, dtype=torch.bool)
    pad[2, 3:] = True
    out = layer(h, AdapterContext(scene=scene(), pad_mask=pad), TokenLayout(2, 5, 0))
    assert (out[:, :2] != h[:, :2]).any(-1).all()  # the prefix tokens now receive the scene
    assert torch.equal(out[2, 2 + 3 :], h[2, 2 + 3 :])  # padded frames still exactly untouched
    assert (out[:, 2:][~pad] != h[:, 2:][~pad]).any(-1).all()
