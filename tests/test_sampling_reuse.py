"""Stage-level reuse across sampling steps: Stage 2 text + scene sampling runs the ViT once
per sample, SceneCo's scene keys/values once per run, never CaKey's modulator under the all-zero
keyframe mask, and gives the same motion (float tolerance) as the uncached path with CaKey evaluated."""

from __future__ import annotations

import contextlib

import pytest
import torch
from test_sceneco import perturb
from test_stages import TINY, TINY_VIT, stage0_ckpt, stage1_adapters  # noqa: F401 (module fixtures)

from sceneadapt.backbones import MDM
from sceneadapt.stages import SceneAware
from sceneadapt.stages.common import Conditions
from sceneadapt.diffusion.samplers import SamplingOptions

torch.set_num_threads(2)


def count(module: torch.nn.Module) -> list[int]:
    n = [0]
    module.register_forward_hook(lambda *_: n.__setitem__(0, n[0] + 1))
    return n


@pytest.mark.parametrize("sampler, lengths", [("dpm++2m", [16, 16]), ("ddim", [16, 11])])
def test_stage2_sampling_reuses_scene_work_and_skips_cakey(stage0_ckpt, stage1_adapters, sampler, lengths):  # noqa: F811
    s2 = SceneAware(base_ckpt=str(stage0_ckpt), adapters=str(stage1_adapters), **TINY_VIT).eval()
    perturb(s2.handle.layers["sceneco"], scale=0.3, seed=3)  # a trained SceneCo: far from the identity
    vit, keys = count(s2.scene_encoder), count(s2.handle.layers["sceneco"][0].w_k)
    cakey = count(s2.handle.layers["cakey"][0])
    emb = torch.randn(2, 16, generator=torch.Generator().manual_seed(0))
    grid = (torch.rand(2, 1, 24, 24, 24, generator=torch.Generator().manual_seed(1)) > 0.8).float()
    kw = dict(w_t=2.0, w_s=1.5, steps=4, seed=5, sampler=sampler, progress=False)
    fast = s2.sample(Conditions(text_emb=emb, scene=grid), lengths, SamplingOptions(**kw))
    assert (vit[0], keys[0], cakey[0]) == (1, 1, 0)

    s2.handle.static_cache = lambda **_: contextlib.nullcontext()  # the uncached path, with CaKey evaluated on m = 0
    T = max(lengths)
    zeros_mask = torch.zeros(2, T, dtype=torch.bool)
    ref = s2.sample(Conditions(text_emb=emb, scene=grid, keyframes=torch.zeros(2, T, 263), key_mask=zeros_mask), lengths, SamplingOptions(**kw))
    assert keys[0] == 1 + 4 and cakey[0] == 4  # one key projection and one CaKey call per step
    torch.testing.assert_close(fast, ref, rtol=1e-5, atol=1e-5)
    assert not torch.allclose(fast, s2.sample(Conditions(text_emb=emb), lengths, SamplingOptions(**kw)), atol=1e-3)  # the scene matters


def test_an_all_false_pad_mask_is_the_same_as_none():
    torch.manual_seed(0)
    m = MDM(text_dim=16, latent_dim=32, num_layers=2, num_heads=4, ff_size=64, dropout=0.0).eval()
    x, t, text = torch.randn(3, 9, 263), torch.tensor([0, 5, 900]), torch.randn(3, 16)
    with torch.inference_mode():
        torch.testing.assert_close(m(x, t, text, pad_mask=torch.zeros(3, 9, dtype=torch.bool)), m(x, t, text, pad_mask=None),
                                   rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("with_keys", [False, True])
def test_stage2_in_row_chunks_with_the_static_cache_equals_one_uncached_call(stage0_ckpt, stage1_adapters, monkeypatch, with_keys):  # noqa: F811
    """Dual CFG (3 terms) evaluated one row per backbone call, CaKey's split modulator and SceneCo's
    folded factors reused across steps, against one 3B-row call per step with nothing reused."""
    import sceneadapt.diffusion.guidance as guidance

    s2 = SceneAware(base_ckpt=str(stage0_ckpt), adapters=str(stage1_adapters), **TINY_VIT).eval()
    perturb(s2.handle.layers["sceneco"], scale=0.3, seed=3)
    perturb(s2.handle.layers["cakey"], scale=0.3, seed=4)  # a trained CaKey: far from the identity
    emb = torch.randn(2, 16, generator=torch.Generator().manual_seed(0))
    grid = (torch.rand(2, 1, 24, 24, 24, generator=torch.Generator().manual_seed(1)) > 0.8).float()
    keys = {}
    if with_keys:
        mask = torch.zeros(2, 16, dtype=torch.bool)
        mask[:, ::5] = True
        keys = dict(keyframes=torch.randn(2, 16, 263, generator=torch.Generator().manual_seed(2)), key_mask=mask)
    kw = dict(w_t=2.0, w_s=1.5, steps=4, seed=5, sampler="ddim", progress=False)
    calls = count(s2.backbone)
    monkeypatch.setattr(guidance, "CPU_TOKENS_PER_CALL", 16)  # one 16-frame row per call
    fast = s2.sample(Conditions(text_emb=emb, scene=grid, **keys), [16, 16], SamplingOptions(**kw))
    assert calls[0] == 4 * 6
    monkeypatch.setattr(guidance, "CPU_TOKENS_PER_CALL", 10**6)
    s2.handle.static_cache = lambda **_: contextlib.nullcontext()
    ref = s2.sample(Conditions(text_emb=emb, scene=grid, **keys), [16, 16], SamplingOptions(**kw))
    assert calls[0] == 4 * 6 + 4
    torch.testing.assert_close(fast, ref, rtol=1e-5, atol=1e-5)
