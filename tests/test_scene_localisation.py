"""Where scene tokens and SceneCo's queries are (paper §"Stage 2"; docs/scene.md, "Where tokens and queries
are"): the ViT's metric patch code against a hand computation, identity at initialisation with each option,
the query code reaching the output once W_O is trained, the folded sampling form equal to the direct one,
adapter-file round trips with the options, older files loading as before, finer patches and a fitted
extent end to end, unknown option values refused by name, a tiny Stage 2 training with both options on."""

from __future__ import annotations

import contextlib
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors import safe_open
from safetensors.torch import save_file
from stage_fakes import FakeDataModule
from test_sceneco import perturb, stage1
from test_stages import _fit, stage0_ckpt, stage1_adapters  # noqa: F401 (module fixtures)
from tiny_backbones import BACKBONES, call, cond, make_inputs
from tiny_stage_files import TINY_VIT

from sceneadapt.adapters import AdapterContext, BackboneSpec, SceneCoAdapter, SceneCoConfig, TokenLayout, read_adapter_config
from sceneadapt.adapters.io import META_KEY, config_path, load_adapters
from sceneadapt.errors import InputError
from sceneadapt.scene import LocalGridSpec, VoxelViT, VoxelViTConfig
from sceneadapt.scene.local import fit_extent
from sceneadapt.scene.position import fourier_code, patch_centres
from sceneadapt.stages import Inbetweening, SceneAware
from sceneadapt.stages.common import Conditions
from sceneadapt.diffusion.samplers import SamplingOptions

torch.set_num_threads(2)
REPO = Path(__file__).resolve().parents[1]
LEGACY = REPO / "tests" / "fixtures" / "legacy_adapters"
DS = 24
LAYOUT4 = {"patches": [2, 1, 2], "extent": [[-4.4, 4.4], [0.0, 2.4], [-4.0, 4.8]]}  # 4 patches: the folded form runs
ROOT = SceneCoConfig(heads=2, query_position="root")
METRIC = VoxelViTConfig(width=32, depth=1, heads=2, pos_encoding="metric")
BOTH = dict(vit=METRIC, sceneco=ROOT)


def layer(query_position: str = "root", seed: int = 0, distance_bias: float = 0.0) -> SceneCoAdapter:
    spec = BackboneSpec(blocks="b.*", hook="attn", layout="batch_first", prefix_tokens=1, width=32)
    torch.manual_seed(seed)
    cfg = SceneCoConfig(scene_dim=DS, num_patches=4, heads=2, query_position=query_position,
                        patch_layout=LAYOUT4 if query_position == "root" else None, distance_bias=distance_bias)
    return SceneCoAdapter(cfg, spec, 0)


def inputs(seed: int = 1) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(3, 6, 32, generator=g), torch.randn(3, 4, DS, generator=g), torch.randn(3, 5, 2, generator=g) * 2


# ---------------------------------------------------------------------- the metric code
def test_metric_code_matches_a_hand_computation_for_one_patch():
    vit = VoxelViT(METRIC).eval()
    assert vit.pos_embed is None and not any("pos_embed" in k for k in vit.state_dict())
    assert "patch_code" not in vit.state_dict()  # a fixed function of the grid: rebuilt, never saved
    # patch (1, 2, 3) of the 4³ patches of the default grid: x slowest, z fastest -> token 27
    cx, cy, cz = -4.4 + 1.5 * 8.8 / 4, 0.0 + 2.5 * 2.4 / 4, -4.0 + 3.5 * 8.8 / 4
    assert VoxelViTConfig(**{**METRIC.to_dict()}).patch_centres[27].tolist() == pytest.approx([cx, cy, cz])
    lam = [0.5 * 32 ** (k / 7) for k in range(8)]  # 0.5 m .. 16 m, geometric
    hand = [f(2 * math.pi * c / w) for c in (cx, cy, cz) for w in lam for f in (math.sin, math.cos)]
    torch.testing.assert_close(vit.patch_code[0, 27].double(), torch.tensor(hand, dtype=torch.float64), atol=1e-6, rtol=0)
    seen = {}
    vit.encoder.register_forward_pre_hook(lambda m, a: seen.setdefault("x", a[0].detach()))
    with torch.no_grad():
        vit(torch.zeros(1, 1, 24, 24, 24))  # an empty grid: every patch embeds to the conv bias
        want = vit.patch_embed.bias + vit.pos_proj.weight @ torch.tensor(hand, dtype=torch.float32) + vit.pos_proj.bias
    torch.testing.assert_close(seen["x"][0, 1 + 27], want, atol=1e-5, rtol=0)
    torch.testing.assert_close(seen["x"][0, 0], vit.cls_token[0, 0])  # the class token has no place


def test_patch_centres_follow_patch_size_and_extent():
    spec = LocalGridSpec(extent=((-4.4, 4.4), (0.0, 2.0), (-4.0, 4.8)))
    c = patch_centres(spec.shape, spec.extent, 4)
    assert c.shape == (216, 3) and c[:, 1].max() == pytest.approx(2.0 - 2.0 / 12)
    assert fourier_code(c).shape == (216, 48)


# ---------------------------------------------------------------------- SceneCo with query positions
@pytest.mark.parametrize("name", BACKBONES)
@pytest.mark.parametrize("query_position", ["none", "root"])
def test_identity_at_init_with_each_option(name, query_position):
    model, spec, handle = stage1(name)
    inp = make_inputs()
    with handle.conditions(**cond(inp)):
        ref = call(model, inp)
    vit = VoxelViT(METRIC)
    B, T = inp["x_t"].shape[:2]
    grid = (torch.rand(B, 1, 24, 24, 24, generator=torch.Generator().manual_seed(0)) > 0.8).float()
    layout = {"patches": [4, 4, 4], "extent": [list(e) for e in vit.grid_spec.extent]}
    handle.add("sceneco", SceneCoConfig(scene_dim=32, num_patches=64, heads=2, query_position=query_position,
                                        patch_layout=layout if query_position == "root" else None))
    for s in (vit(grid), None):
        with handle.conditions(**cond(inp, scene=s)) as ctx:
            ctx.root_xz = torch.randn(B, T, 2)
            assert torch.equal(call(model, inp), ref)
    handle.remove()


def test_the_query_code_moves_the_output_once_w_o_is_trained():
    lay = TokenLayout(1, 5, 0)
    h, s, r = inputs()
    for qp in ("root", "none"):
        sc = layer(qp)
        perturb(sc, scale=0.3)
        out = sc(h, AdapterContext(scene=s, root_xz=r), lay)
        moved = sc(h, AdapterContext(scene=s, root_xz=r + torch.tensor([1.5, -0.7])), lay)
        if qp == "root":
            assert (out - moved)[:, 1:].abs().amax() > 1e-3  # every frame hears where it is
            assert torch.equal(out[:, :1], moved[:, :1])  # the text token still gets nothing
        else:
            assert torch.equal(out, moved)  # the paper's queries ignore the root
    with pytest.raises(InputError, match=r"root_xz: SceneCo with query_position='root' needs .*\(3, 5, 2\).*got none"):
        layer("root")(h, AdapterContext(scene=s), lay)


@pytest.mark.parametrize("distance_bias", [0.0, 0.5])
@pytest.mark.parametrize("has_scene", [None, [True, False, True], [False, False, False]])
def test_folded_sampling_form_equals_the_direct_form(has_scene, distance_bias, monkeypatch):
    sc = layer("root", distance_bias=distance_bias)
    perturb(sc, scale=0.3)
    h, s, r = inputs()
    hs = None if has_scene is None else torch.tensor(has_scene)
    lay = TokenLayout(1, 5, 0)
    folded = []
    real = SceneCoAdapter._folded
    monkeypatch.setattr(SceneCoAdapter, "_folded", lambda self, *a: folded.append(1) or real(self, *a))
    with torch.no_grad():
        direct = sc(h, AdapterContext(scene=s, has_scene=hs, root_xz=r), lay)
        ctx = AdapterContext(scene=s, has_scene=hs, root_xz=r)
        ctx._static = {}  # inside handle.static_cache(), autograd off
        fast = sc(h, ctx, lay)
        again = sc(h, ctx, lay)  # a second step reuses the factors...
        ctx.root_xz = r + 1.0
        other = sc(h, ctx, lay)  # ...but never a stale query code
    assert len(folded) == 1
    torch.testing.assert_close(fast, direct, atol=1e-5, rtol=1e-5)
    assert torch.equal(again, fast)
    torch.testing.assert_close(other, sc(h, AdapterContext(scene=s, has_scene=hs, root_xz=r + 1.0), lay), atol=1e-5, rtol=1e-5)


def test_distance_bias_starts_local_and_is_identity_at_init():
    """With β₀ > 0 each frame's attention starts on the patches nearest its root (and farther patches get less
    the larger β₀); W_O zero keeps the layer the identity; β is learnable; the option needs root queries."""
    h, s, r = inputs()
    lay = TokenLayout(1, 5, 0)
    r = torch.tensor([[-2.2, -1.8], [2.2, 2.6], [-2.2, 2.6], [2.2, -1.8], [0.0, 0.4]]).expand(3, -1, -1)
    centres = SceneCoConfig(num_patches=4, patch_layout=LAYOUT4).patch_centres_xz().float()
    nearest = (r[0][:, None] - centres[None]).square().sum(-1).argmin(-1)  # (5,) the patch under each root

    def near_mass(sc):  # the attention mass each frame puts on its nearest patch, over heads
        w = sc.attention_weights(h, AdapterContext(scene=s, root_xz=r), lay)  # (B, H, T, P)
        return float(w[:, :, torch.arange(5), nearest].mean())

    with torch.no_grad():
        masses = [near_mass(layer("root", distance_bias=b)) for b in (0.0, 0.2, 2.0)]
    assert masses[0] < 0.5 < masses[1] < masses[2]  # ~1/4 without; local with, more so with a larger β₀
    sc = layer("root", distance_bias=0.5)
    assert torch.equal(sc(h, AdapterContext(scene=s, root_xz=r), lay), h)  # W_O = 0: the identity
    assert sc.log_beta.requires_grad and sc.log_beta.shape == (2,)
    with pytest.raises(ValueError, match="distance_bias > 0 needs query_position='root'"):
        SceneCoConfig(distance_bias=0.5)
    with pytest.raises(ValueError, match="distance_bias must be a finite number >= 0"):
        SceneCoConfig(query_position="root", distance_bias=-1.0)


# ---------------------------------------------------------------------- Stage 2 with the options
def test_stage2_with_both_options_starts_as_stage1_and_files_round_trip(stage0_ckpt, stage1_adapters, tmp_path):  # noqa: F811
    s1 = Inbetweening.from_adapter_file(stage0_ckpt, stage1_adapters)
    s2 = SceneAware(base_ckpt=str(stage0_ckpt), adapters=str(stage1_adapters), **BOTH).eval()
    cfg = s2.handle.configs["sceneco"]
    assert cfg.query_position == "root" and cfg.patch_layout["patches"] == [4, 4, 4] and s2.reads_root
    x, t = torch.randn(2, 16, 263), torch.tensor([1, 9])
    key = torch.zeros(2, 16, dtype=torch.bool)
    key[:, [0, 15]] = True
    pad = torch.zeros(2, 16, dtype=torch.bool)
    grid = (torch.rand(2, 1, 24, 24, 24, generator=torch.Generator().manual_seed(0)) > 0.8).float()
    has = torch.ones(2, dtype=torch.bool)
    with torch.no_grad():
        ref = s1.denoise(x, t, x, key, pad)
        out = s2.adapted_call(x, t, torch.zeros(2, 16), True, pad, keyframes=x, key_mask=key,
                              scene=s2.encode_scene(grid), has_scene=has)
    torch.testing.assert_close(out, ref, atol=1e-6, rtol=0)

    perturb(s2.handle.layers["sceneco"], scale=0.3, seed=3)
    perturb(s2.scene_encoder, scale=0.05, seed=4)
    path = s2.save_adapter_file(tmp_path / "both.safetensors")
    saved = read_adapter_config(path)
    assert saved["configs"]["sceneco"]["query_position"] == "root"
    assert saved["extra_modules"]["scene_encoder"]["config"]["pos_encoding"] == "metric"
    rebuilt = SceneAware.from_adapter_file(stage0_ckpt, path)
    with torch.no_grad():
        a = s2.adapted_call(x, t, torch.zeros(2, 16), True, pad, keyframes=x, key_mask=key,
                            scene=s2.encode_scene(grid), has_scene=has)
        b = rebuilt.adapted_call(x, t, torch.zeros(2, 16), True, pad, keyframes=x, key_mask=key,
                                 scene=rebuilt.encode_scene(grid), has_scene=has)
        moved = x.clone()
        moved[..., 1] += 1.0 / s2.std[1]  # every root 1 m further along x
        c = s2.adapted_call(moved, t, torch.zeros(2, 16), True, pad, keyframes=x, key_mask=key,
                            scene=s2.encode_scene(grid), has_scene=has)
    assert torch.equal(a, b)  # same weights, same configs: bit for bit
    assert not torch.allclose(a, c, atol=1e-4)  # the root channel reaches SceneCo

    # sampling (folded SceneCo inside the static cache) against the uncached direct path (training's form)
    small = SceneAware(base_ckpt=str(stage0_ckpt), adapters=str(stage1_adapters),
                       vit=VoxelViTConfig(width=32, depth=1, heads=2, patch_size=12, pos_encoding="metric"),
                       sceneco=ROOT).eval()  # 8 patches x 2 heads <= 32: the folded form runs
    perturb(small.handle.layers["sceneco"], scale=0.3, seed=3)
    folded = []
    first = small.handle.layers["sceneco"][0]
    real = first._folded
    first._folded = lambda *a: folded.append(1) or real(*a)
    tokens = small.encode_scene(grid)
    args = (x, t, torch.zeros(2, 16), True, pad)
    with torch.no_grad():
        direct = small.adapted_call(*args, keyframes=x, key_mask=key, scene=tokens, has_scene=has)
        with small.handle.static_cache():
            fast = [small.adapted_call(*args, keyframes=x, key_mask=key, scene=tokens, has_scene=has) for _ in range(2)]
    assert len(folded) == 1
    torch.testing.assert_close(fast[0], direct, rtol=1e-5, atol=1e-5)
    assert torch.equal(fast[0], fast[1])
    # one sampling step end to end (the root channels feed back through the code: over many steps
    # float rounding grows with the code's frequency, as any x_t-dependent condition's would)
    emb = torch.randn(2, 16, generator=torch.Generator().manual_seed(5))
    kw = dict(w_t=2.0, w_s=1.5, steps=1, seed=5, sampler="ddim", progress=False)
    sampled = small.sample(Conditions(text_emb=emb, scene=grid), [16, 12], SamplingOptions(**kw))
    assert len(folded) == 2
    small.handle.static_cache = lambda **_: contextlib.nullcontext()
    torch.testing.assert_close(sampled, small.sample(Conditions(text_emb=emb, scene=grid), [16, 12], SamplingOptions(**kw)), rtol=1e-4, atol=1e-4)


def test_finer_patches_and_a_fitted_extent_end_to_end(stage0_ckpt, tmp_path):  # noqa: F811
    extent = [-4.4, 4.4, 0.0, 2.0, -4.0, 4.8]
    m = SceneAware(base_ckpt=str(stage0_ckpt), adapters=None, grid_extent=extent,
                   vit=VoxelViTConfig(width=32, depth=1, heads=2, patch_size=4, pos_encoding="metric"), sceneco=ROOT)
    assert m.scene_encoder.num_patches == 216 and m.handle.configs["sceneco"].num_patches == 216
    assert m.handle.configs["sceneco"].patch_layout == {"patches": [6, 6, 6], "extent": [[-4.4, 4.4], [0.0, 2.0], [-4.0, 4.8]]}
    assert m.grid_spec.flat_extent() == extent
    _fit(m, FakeDataModule(mixed=True), tmp_path, steps=2)
    path = m.save_adapter_file(tmp_path / "fine.safetensors")
    back = SceneAware.from_adapter_file(stage0_ckpt, path)
    assert back.grid_spec == m.grid_spec and back.handle.configs["sceneco"] == m.handle.configs["sceneco"]
    emb = torch.randn(1, 16)
    grid = (torch.rand(1, 1, 24, 24, 24) > 0.8).float()
    out = back.sample(Conditions(text_emb=emb, scene=grid), [12], SamplingOptions(steps=2, seed=1, progress=False))
    assert out.shape == (1, 12, 263) and torch.isfinite(out).all()
    with pytest.raises(InputError, match=r"sceneco.patch_layout: is .* but the scene encoder gives"):
        SceneAware(base_ckpt=str(stage0_ckpt), adapters=None, grid_extent=extent, vit=METRIC,
                   sceneco=SceneCoConfig(heads=2, query_position="root", patch_layout=LAYOUT4))


def test_a_tiny_stage2_trains_with_both_options(stage0_ckpt, stage1_adapters, tmp_path):  # noqa: F811
    m = SceneAware(base_ckpt=str(stage0_ckpt), adapters=str(stage1_adapters), **BOTH)
    before = {k: v.clone() for k, v in m.handle.state_dict().items() if "pos" in k}
    assert {k.split(".")[-2] for k in before} == {"q_pos", "k_pos", "pos_proj"}
    _fit(m, FakeDataModule(mixed=True), tmp_path, steps=3)
    after = m.handle.state_dict()
    assert all(not torch.equal(v, after[k]) for k, v in before.items())  # every position map learnt


# ---------------------------------------------------------------------- old files, bad input
def test_legacy_stage2_file_loads_with_the_old_behaviour():
    s2 = SceneAware.from_adapter_file(LEGACY / "stage0.ckpt", LEGACY / "sceneco_vit.safetensors")
    assert s2.scene_encoder.config.pos_encoding == "learned" and s2.scene_encoder.pos_embed is not None
    cfg = s2.handle.configs["sceneco"]
    assert cfg.query_position == "none" and cfg.patch_layout is None and not s2.reads_root
    assert all(layer.q_pos is None and layer.k_pos is None for layer in s2.handle.layers["sceneco"])


def test_unknown_option_values_are_refused_by_name(stage0_ckpt):  # noqa: F811
    with pytest.raises(InputError, match=r"^sceneco: .*query_position must be one of \('none', 'root'\), got 'ahead'"):
        SceneAware(base_ckpt=str(stage0_ckpt), adapters=None, **{**TINY_VIT, "sceneco": {"query_position": "ahead"}})
    with pytest.raises(InputError, match=r"^vit: .*pos_encoding must be one of \('learned', 'metric'\), got 'rotary'"):
        SceneAware(base_ckpt=str(stage0_ckpt), adapters=None, **{**TINY_VIT, "vit": {"pos_encoding": "rotary"}})
    with pytest.raises(ValueError, match="needs scene_tokens='patch'"):
        SceneCoConfig(scene_tokens="class", query_position="root")


def _rewrite(path: Path, out: Path, edit) -> Path:
    """A copy of an adapter file whose stored config went through ``edit`` (both the header and the JSON)."""
    with safe_open(str(path), framework="pt") as f:
        tensors = {k: f.get_tensor(k) for k in f.keys()}
        config = json.loads(f.metadata()[META_KEY])
    edit(config)
    text = json.dumps(config, indent=2, sort_keys=True)
    save_file(tensors, str(out), metadata={META_KEY: text})
    config_path(out).write_text(text + "\n")
    return out


def test_a_saved_config_with_an_unknown_option_is_refused_naming_the_file(stage0_ckpt, tmp_path):  # noqa: F811
    good = SceneAware(base_ckpt=str(stage0_ckpt), adapters=None, **TINY_VIT).save_adapter_file(tmp_path / "good.safetensors")
    enc = _rewrite(good, tmp_path / "enc.safetensors",
                   lambda c: c["extra_modules"]["scene_encoder"]["config"].update(pos_encoding="rotary"))
    qp = _rewrite(good, tmp_path / "qp.safetensors", lambda c: c["configs"]["sceneco"].update(query_position="ahead"))
    for path, option in ((enc, "pos_encoding"), (qp, "query_position")):
        with pytest.raises(InputError, match=rf"^{path}: bad .*{option}.*got '(rotary|ahead)'"):
            SceneAware.from_adapter_file(stage0_ckpt, path)
        m = SceneAware(base_ckpt=str(stage0_ckpt), adapters=None, **TINY_VIT)
        m.handle.remove()
        with pytest.raises(InputError, match=rf"^{path}: bad .*{option}"):
            load_adapters(m.backbone, path)
    res = subprocess.run([sys.executable, "-m", "sceneadapt", "generate", "--ckpt", str(stage0_ckpt), "--adapters", str(enc),
                          "--text", "a person walks", "--steps", "1", "--sampler", "ddim", "--video", "none", "--out", str(tmp_path / "out")],
                         capture_output=True, text=True, cwd=tmp_path, timeout=300)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1 and "Traceback" not in res.stderr, res.stderr[-2000:]
    assert str(enc) in lines[0] and "pos_encoding" in lines[0]


def test_fit_extent_holds_the_asked_share():
    g = torch.Generator().manual_seed(0)
    pts = torch.randn(4000, 3, generator=g).double() * torch.tensor([1.0, 0.3, 2.0]) + torch.tensor([0.0, 1.0, 0.5])
    ext = fit_extent(pts, 0.95, lo=(None, 0.0, None))
    assert ext[1][0] == 0.0
    for a, (lo, hi) in enumerate(ext):
        inside = ((pts[:, a] >= lo) & (pts[:, a] <= hi)).double().mean()
        assert 0.95 <= inside < 0.96
    assert ext[2][1] - ext[2][0] == pytest.approx(2 * 1.96 * 2.0, rel=0.08)  # a Gaussian's central 95%
