"""No repeated work across sampling steps: SceneCo's scene keys/values are computed once
per ``handle.static_cache()`` scope (folded into its query/output projections) and equal the direct
computation to float tolerance; the cache recomputes when the scene changes and is off in training."""

from __future__ import annotations

import pytest
import torch
from test_sceneco import DS, NP, perturb, scene, stage1
from tiny_backbones import call, cond, make_inputs

from sceneadapt.adapters import AdapterContext, BackboneSpec, SceneCoAdapter, SceneCoConfig, TokenLayout

torch.set_num_threads(2)


def counting(layer: SceneCoAdapter) -> list[int]:
    """Count the key projections a layer runs (one per computation of its keys/values)."""
    calls = [0]
    layer.w_k.register_forward_hook(lambda *_: calls.__setitem__(0, calls[0] + 1))
    return calls


@pytest.mark.parametrize("tokens, heads, attn_dim", [("patch", 4, None), ("class", 4, None), ("patch", 4, 16)])
def test_cached_layer_equals_direct_and_computes_keys_once(tokens, heads, attn_dim):
    """Folded form (H·P <= attention width) and the plain cached keys/values (H·P > width: 4·64 > 16)."""
    spec = BackboneSpec(blocks="b.*", hook="attn", layout="batch_first", prefix_tokens=1, width=32)
    layer = SceneCoAdapter(SceneCoConfig(scene_tokens=tokens, scene_dim=DS, num_patches=NP, heads=heads, attn_dim=attn_dim), spec, 0)
    perturb(layer, scale=0.3)
    s = scene() if tokens == "patch" else scene()[:, :1]
    has = torch.tensor([True, False, True])
    pad = torch.zeros(3, 5, dtype=torch.bool)
    pad[2, 3:] = True
    lay = TokenLayout(1, 5, 0)
    store: dict = {}
    calls = counting(layer)
    with torch.no_grad():
        for step in range(3):  # three "sampling steps": new activations, same scene
            h = torch.randn(3, 6, 32, generator=torch.Generator().manual_seed(step))
            direct = layer(h, AdapterContext(scene=s, has_scene=has, pad_mask=pad), lay)
            ctx = AdapterContext(scene=s, has_scene=has, pad_mask=pad)
            ctx._static = store
            cached = layer(h, ctx, lay)
            torch.testing.assert_close(cached, direct, rtol=1e-5, atol=1e-5)
            assert torch.equal(cached[2, 4:], h[2, 4:])  # padded frames still bit for bit
    assert calls[0] == 3 + 1  # the direct path every step, the cached path once


def test_handle_cache_over_steps_recomputes_on_a_new_scene_and_is_off_with_autograd():
    model, _, handle = stage1("mdm")
    handle.add("sceneco", SceneCoConfig(scene_dim=DS, num_patches=NP))
    perturb(handle.layers["sceneco"], scale=0.3)
    calls = counting(handle.layers["sceneco"][0])
    inp = make_inputs()
    s1, s2 = scene(seed=2), scene(seed=3)
    with torch.no_grad():
        ref = {}
        for name, s in (("s1", s1), ("s2", s2)):
            with handle.conditions(**cond(inp, scene=s)):
                ref[name] = call(model, inp)
        calls[0] = 0
        with handle.static_cache():
            outs = []
            for s in (s1, s1, s1, s2, s2):
                with handle.conditions(**cond(inp, scene=s)):
                    outs.append(call(model, inp))
            s2.mul_(2.0)  # an in-place change of the same tensor: its version counter moves
            with handle.conditions(**cond(inp, scene=s2)):
                changed = call(model, inp)
        assert calls[0] == 3  # s1 once, s2 once, s2 again after the in-place write
        for out, name in zip(outs, ("s1", "s1", "s1", "s2", "s2")):
            torch.testing.assert_close(out, ref[name], rtol=1e-5, atol=1e-5)
        with handle.conditions(**cond(inp, scene=s2)):
            torch.testing.assert_close(changed, call(model, inp), rtol=1e-5, atol=1e-5)
        assert handle._static_store is None  # emptied on exit
    calls[0] = 0
    with handle.static_cache():  # autograd on: training never sees a stale or detached value
        for _ in range(2):
            with handle.conditions(**cond(inp, scene=s1)):
                call(model, inp).sum().backward()
    assert calls[0] == 2
    handle.remove()
