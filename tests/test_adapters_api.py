"""The injection API on two different backbones (sceneadapt's MDM and a pre-norm batch-first
transformer): identity at init, training, sparse modulation checked at the hook, exact removal,
disabled(), hooks in every autograd/eval mode (PyTorch's fused fast path), strict matching, registry."""

from __future__ import annotations

import pytest
import torch
from tiny_backbones import BACKBONES, call, cond, make_backbone, make_inputs, same_state, state_copy
from torch import nn

from sceneadapt.adapters import (
    Adapter,
    AdapterHandle,
    BackboneSpec,
    CaKeyConfig,
    LoRAConfig,
    get_adapter_kind,
    inject,
    register_adapter,
    registered_kinds,
    unregister_adapter,
)
from sceneadapt.errors import InputError

torch.set_num_threads(2)
# the bare eval/no_grad reference runs take PyTorch's fused path, which warns about nested tensors
pytestmark = pytest.mark.filterwarnings("ignore:The PyTorch API of nested tensors:UserWarning")


def hooked_module(model: nn.Module, spec: BackboneSpec, i: int) -> nn.Module:
    return model.get_submodule(spec.blocks.replace("*", str(i))).get_submodule(spec.hook)


def record(mod: nn.Module, store: list, spec: BackboneSpec):
    def hook(m, args, out):
        a = out[0] if isinstance(out, tuple) else out
        store.append((a.transpose(0, 1) if spec.layout == "seq_first" else a).detach().clone())

    return mod.register_forward_hook(hook)


def train_steps(model, handle, inp, steps=5, lr=3e-2):
    opt = torch.optim.Adam(handle.trainable_parameters(), lr=lr)
    target = torch.randn_like(inp["x_t"])
    for _ in range(steps):
        with handle.conditions(**cond(inp)):
            loss = (call(model, inp) - target).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()


@pytest.mark.parametrize("name", BACKBONES)
def test_cakey_lifecycle_on_two_backbones(name):
    model, spec = make_backbone(name)
    model.requires_grad_(False)
    inp = make_inputs()
    base_out, base_state = call(model, inp), state_copy(model)

    handle = inject(model, spec, {"cakey": CaKeyConfig(sparse=True)})
    assert isinstance(handle, AdapterHandle) and handle.num_blocks == spec.num_blocks
    with handle.conditions(**cond(inp)):
        assert torch.equal(call(model, inp), base_out)  # CaKey starts as the exact identity
    assert all(p.requires_grad for p in handle.trainable_parameters())
    assert not any(p.requires_grad for p in model.parameters())

    train_steps(model, handle, inp)
    with handle.conditions(**cond(inp)):
        trained = call(model, inp)
    assert not torch.allclose(trained, base_out, atol=1e-4)
    with handle.disabled():
        assert torch.equal(call(model, inp), base_out)

    # sparse modulation, checked at the hook of every block: a probe registered before the adapter
    # sees `a`, one registered after sees CaKey(a); they differ exactly at the keyframe rows
    handle.remove()
    before: list = []
    probes = [record(hooked_module(model, spec, i), before, spec) for i in range(spec.num_blocks)]
    handle2 = inject(model, spec, {"cakey": handle.configs["cakey"]})
    handle2.layers.load_state_dict(handle.layers.state_dict())
    after: list = []
    probes += [record(hooked_module(model, spec, i), after, spec) for i in range(spec.num_blocks)]
    with handle2.conditions(**cond(inp)):
        assert torch.equal(call(model, inp), trained)
    P = spec.prefix_tokens
    for a, a_mod in zip(before, after):
        changed = (a != a_mod).any(-1)  # (B, S)
        assert not changed[:, :P].any()  # prefix tokens untouched
        assert torch.equal(changed[:, P:], inp["key_mask"])  # exactly the keyframes
    handle2.remove()
    for p in probes:
        p.remove()

    assert torch.equal(call(model, inp), base_out)  # bitwise, after remove()
    assert same_state(state_copy(model), base_state)
    assert not model._forward_hooks and not model._forward_pre_hooks


def test_dense_ablation_changes_every_motion_frame():
    model, spec = make_backbone("prenorm")
    inp = make_inputs()
    base = call(model, inp)
    handle = inject(model, spec, {"cakey": CaKeyConfig(sparse=False)})
    with handle.conditions(**cond(inp)):
        assert torch.equal(call(model, inp), base)
    train_steps(model, handle, inp, steps=3)
    seen: list = []
    handle.remove()
    probe = record(hooked_module(model, spec, 0), seen, spec)
    h2 = inject(model, spec, {"cakey": handle.configs["cakey"]})
    h2.layers.load_state_dict(handle.layers.state_dict())
    after: list = []
    probe2 = record(hooked_module(model, spec, 0), after, spec)
    with h2.conditions(**cond(inp)):
        call(model, inp)
    changed = (seen[0] != after[0]).any(-1)
    assert not changed[:, :2].any() and changed[:, 2:].all()
    for p in (probe, probe2):
        p.remove()
    h2.remove()


@pytest.mark.parametrize("name", ["encoder", "encoder_bf", "mdm"])
@pytest.mark.parametrize("mode", ["train", "eval", "no_grad", "inference_mode"])
def test_hooks_fire_in_every_mode_and_never_see_nested(name, mode):
    model, spec = make_backbone(name)
    inp = make_inputs()
    calls: list = []

    class Probe(Adapter):
        kind = "probe"

        def forward(self, h, ctx, layout):
            assert not h.is_nested and h.shape[1] == layout.prefix_tokens + layout.num_motion
            calls.append(self.block_index)
            return h

    register_adapter("probe", CaKeyConfig, Probe)
    try:
        handle = inject(model, spec, {"probe": CaKeyConfig()})
        model.train(mode == "train")
        ctx = {"no_grad": torch.no_grad(), "inference_mode": torch.inference_mode()}.get(mode)
        fast_before = torch.backends.mha.get_fastpath_enabled()
        with ctx if ctx is not None else torch.enable_grad(), handle.conditions(**cond(inp)):
            out = call(model, inp)
        assert calls == list(range(spec.num_blocks))
        assert torch.backends.mha.get_fastpath_enabled() == fast_before  # switched back after the call
        with torch.no_grad():
            model.eval()
            with handle.disabled():
                bare = call(model, inp)  # fast path allowed again: no hook calls
        assert calls == list(range(spec.num_blocks))
        valid = ~inp["pad_mask"]  # the fused path returns zeros at padded frames; compare real frames
        torch.testing.assert_close(out[valid], bare[valid], atol=1e-5, rtol=1e-5)
        handle.remove()
    finally:
        unregister_adapter("probe")


def test_trained_cakey_applies_under_inference_mode_batch_first():
    model, spec = make_backbone("encoder_bf")
    inp = make_inputs()
    handle = inject(model, spec, {"cakey": CaKeyConfig()})
    train_steps(model, handle, inp, steps=3)
    model.eval()
    with handle.conditions(**cond(inp)):
        ref = call(model, inp)
    with torch.inference_mode(), handle.conditions(**cond(inp)):
        fast = call(model, inp)
    with torch.inference_mode(), handle.disabled():
        bare = call(model, inp)
    valid = ~inp["pad_mask"]
    torch.testing.assert_close(fast[valid], ref.detach()[valid], atol=1e-5, rtol=1e-5)
    assert not torch.allclose(fast[valid], bare[valid], atol=1e-4)
    handle.remove()


def test_stacked_guidance_batch_equals_separate_calls():
    model, spec = make_backbone("mdm")
    inp = make_inputs(B=2)
    handle = inject(model, spec, {"cakey": CaKeyConfig()})
    train_steps(model, handle, inp, steps=2)
    model.eval()
    with torch.no_grad():
        with handle.conditions(**cond(inp)):
            one = call(model, inp)
        two = {k: torch.cat([v, v]) for k, v in inp.items()}
        with handle.conditions(**cond(two)):
            stacked = call(model, two)
    torch.testing.assert_close(stacked, torch.cat([one, one]), atol=1e-5, rtol=1e-5)
    handle.remove()


def test_lora_identity_training_and_exact_removal():
    for name in BACKBONES:
        model, spec = make_backbone(name)
        inp = make_inputs()
        base, state = call(model, inp), state_copy(model)
        handle = inject(model, spec, {"lora": LoRAConfig(rank=2, alpha=4.0)})
        assert torch.equal(call(model, inp), base)
        opt = torch.optim.Adam(handle.trainable_parameters(), lr=1e-2)
        for _ in range(3):
            loss = call(model, inp).pow(2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        assert not torch.allclose(call(model, inp), base, atol=1e-4)
        with handle.disabled():
            assert torch.equal(call(model, inp), base)
        handle.remove()
        assert torch.equal(call(model, inp), base) and same_state(state_copy(model), state)
        assert all(isinstance(p, nn.Parameter) for p in model.parameters())
    with pytest.raises(ValueError, match="dropout"):
        model, spec = make_backbone("mdm")
        inject(model, spec, {"lora": LoRAConfig(dropout=0.1)})


def test_second_inject_refused_and_add_extends():
    model, spec = make_backbone("mdm")
    handle = inject(model, spec, {"cakey": CaKeyConfig()})
    with pytest.raises(ValueError, match="handle.add"):
        inject(model, spec, {"cakey": CaKeyConfig()})
    with pytest.raises(ValueError, match="already attached"):
        handle.add("cakey", CaKeyConfig())
    handle.remove()
    inject(model, spec, {"cakey": CaKeyConfig()}).remove()  # after remove() a new inject is fine


def test_calls_outside_conditions_fail_loudly():
    model, spec = make_backbone("prenorm")
    inp = make_inputs()
    handle = inject(model, spec, {"cakey": CaKeyConfig()})
    with pytest.raises(RuntimeError, match="outside `handle.conditions"):
        call(model, inp)
    assert torch.backends.mha.get_fastpath_enabled()  # restored even though the forward raised
    handle.remove()


# ------------------------------------------------------------------------------------ bad input
def test_spec_naming_missing_module():
    model, spec = make_backbone("mdm")
    with pytest.raises(InputError, match=r"BackboneSpec.blocks: 'transformer.layers.\*' matches no module.*seqTransEncoder"):
        inject(model, BackboneSpec(blocks="transformer.layers.*", hook="self_attn", width=32), {"cakey": CaKeyConfig()})
    with pytest.raises(InputError, match=r"has no submodule 'attention'.*self_attn"):
        inject(model, BackboneSpec(blocks="seqTransEncoder.layers.*", hook="attention", width=32), {"cakey": CaKeyConfig()})
    with pytest.raises(InputError, match=r"matches 2 blocks .* spec expects 8"):
        inject(model, BackboneSpec(blocks="seqTransEncoder.layers.*", hook="self_attn", width=32, num_blocks=8), {"cakey": CaKeyConfig()})
    with pytest.raises(InputError, match="embed_dim 32"):
        inject(model, BackboneSpec(blocks="seqTransEncoder.layers.*", hook="self_attn", width=64), {"cakey": CaKeyConfig()})
    assert not any(m._forward_hooks or m._forward_pre_hooks for m in model.modules())  # nothing left behind


def test_bad_conditions():
    model, spec = make_backbone("mdm")
    inp = make_inputs(T=12)
    handle = inject(model, spec, {"cakey": CaKeyConfig()})
    short = inp["key_mask"][:, :10]
    with pytest.raises(InputError, match="key_mask: has 10 frames but keyframes has 12"):
        with handle.conditions(**{**cond(inp), "key_mask": short}):
            pass
    with pytest.raises(InputError, match="key_mask: has 10 frames, the backbone runs 12"):
        with handle.conditions(t=inp["t"], keyframes=inp["keyframes"][:, :10], key_mask=short):
            call(model, inp, pad=False)
    nan = inp["keyframes"].clone()
    nan[0, 3, 7] = float("nan")
    with pytest.raises(InputError, match="keyframes: contains 1 NaN/inf"):
        with handle.conditions(**{**cond(inp), "keyframes": nan}):
            pass
    with pytest.raises(InputError, match="key_mask: expected a \\(B, T\\) bool"):
        with handle.conditions(**{**cond(inp), "key_mask": inp["key_mask"].float()}):
            pass
    with pytest.raises(InputError, match="keyframes: has 12 features per frame, CaKey expects 263"):
        with handle.conditions(**{**cond(inp), "keyframes": inp["keyframes"][..., :12]}):
            call(model, inp)
    with pytest.raises(InputError, match="batch size 3 does not match the backbone call's batch 2"):
        with handle.conditions(**cond(inp)):
            call(model, {k: v[:2] for k, v in inp.items()})
    handle.remove()


def test_registry():
    assert get_adapter_kind("cakey").config_cls is CaKeyConfig
    with pytest.raises(InputError, match="unknown adapter kind 'film'.*cakey"):
        get_adapter_kind("film")
    with pytest.raises(ValueError, match="already registered"):
        register_adapter("cakey", LoRAConfig, get_adapter_kind("lora").layer_cls)


def test_registration_refuses_what_an_adapter_file_could_not_save():
    """A config class must be a frozen AdapterConfig dataclass whose default survives the file's JSON, and a
    layer must have one of the two declared forms; both are refused when registered, not at the first save."""
    from dataclasses import dataclass, field

    from sceneadapt.adapters import AdapterConfig, WeightSwapAdapter

    layer = get_adapter_kind("cakey").layer_cls

    @dataclass(frozen=True)
    class Plain:  # a dataclass, but no to_dict/from_dict
        width: int = 4

    @dataclass(frozen=True)
    class Opaque(AdapterConfig):
        scale: complex = 1j  # json cannot store it

    @dataclass(frozen=True)
    class Good(AdapterConfig):
        widths: list[int] = field(default_factory=lambda: [2, 3])

    class NoForm(Adapter):
        pass

    class NoAttach(WeightSwapAdapter):
        pass

    for config_cls, match in ((dict, "must be a dataclass"), (Plain, "must subclass sceneadapt.adapters.AdapterConfig"),
                              (Opaque, "does not survive an adapter file's JSON")):
        with pytest.raises(TypeError, match=match):
            register_adapter("probe", config_cls, layer)
    for layer_cls, match in ((torch.nn.Linear, "must subclass"), (NoForm, "neither forward"), (NoAttach, "without attach")):
        with pytest.raises(TypeError, match=match):
            register_adapter("probe", Good, layer_cls)
    assert "probe" not in registered_kinds()
    register_adapter("probe", Good, layer)  # what passes
    unregister_adapter("probe")
    assert issubclass(get_adapter_kind("lora").layer_cls, WeightSwapAdapter)
    assert not issubclass(get_adapter_kind("sceneco").layer_cls, WeightSwapAdapter)


def test_entry_point_kinds_are_discovered(monkeypatch):
    import sceneadapt.adapters.base as base

    class FakeEntryPoint:
        name = "film"

        def load(self):
            return lambda: register_adapter("film", LoRAConfig, get_adapter_kind("cakey").layer_cls)

    monkeypatch.setattr(base, "_entry_points_loaded", False)
    monkeypatch.setattr(base.metadata, "entry_points", lambda group: [FakeEntryPoint()] if group == base.ENTRY_POINT_GROUP else [])
    try:
        assert get_adapter_kind("film").config_cls is LoRAConfig
    finally:
        unregister_adapter("film")


def test_transformer_encoder_specs():
    from sceneadapt.adapters import infer_transformer_encoder_spec, transformer_encoder_spec

    model, spec = make_backbone("encoder_bf")
    assert infer_transformer_encoder_spec(model, "encoder") == spec == transformer_encoder_spec(
        "encoder", 32, num_blocks=2, batch_first=True
    )
    mdm, mspec = make_backbone("mdm")
    assert infer_transformer_encoder_spec(mdm, "seqTransEncoder") == mspec


def test_lora_applies_under_the_fused_fast_path_conditions():
    model, spec = make_backbone("encoder_bf")
    inp = make_inputs()
    handle = inject(model, spec, {"lora": LoRAConfig(rank=2)})
    with torch.no_grad():
        for p in handle.parameters():
            p.add_(0.1 * torch.randn_like(p))
    model.eval()
    ref = call(model, inp)  # eval with grad enabled: PyTorch's slow path
    with torch.inference_mode():
        fast = call(model, inp)  # would be the fused path without the guard
        with handle.disabled():
            bare = call(model, inp)
    valid = ~inp["pad_mask"]
    torch.testing.assert_close(fast[valid], ref.detach()[valid], atol=1e-5, rtol=1e-5)
    assert not torch.allclose(fast[valid], bare[valid], atol=1e-4)
    handle.remove()


def test_a_spec_wider_than_its_blocks_fails_at_inject():
    """The width is checked where the adapters attach, not at the first forward: an attention module's
    embed_dim, or a hand-written attention's output projection."""
    for name, hook_says in (("encoder_bf", "embed_dim 64"), ("prenorm", "attn has proj.out_features 64")):
        model, spec = make_backbone(name, width=64)
        wide = BackboneSpec(**{**spec.to_dict(), "width": 128})
        with pytest.raises(InputError, match=f"spec says width 128, but .*{hook_says}"):
            inject(model, wide, {"cakey": CaKeyConfig()})
        assert not model._forward_hooks and not model._forward_pre_hooks  # nothing left attached


def test_identity_at_initialisation_on_a_user_backbone():
    """A batch-first ``nn.TransformerEncoder`` called bare takes PyTorch's fused path, which the adapters turn
    off under their hooks: at initialisation CaKey + SceneCo change its valid frames by rounding only (padded
    frames come out zero from the fused path's nested tensors, and carry values otherwise). Built as a stage's
    backbone, the fused path is always off, and initial adapters are exactly the identity."""
    from tiny_backbones import UserDenoiser

    from sceneadapt.adapters import SceneCoConfig
    from sceneadapt.backbones import BackboneClass, build_backbone

    inp = make_inputs()
    valid = ~inp["pad_mask"][..., None]
    scene = torch.randn(3, 8, 16, generator=torch.Generator().manual_seed(2))
    conditions = cond(inp, scene=scene, has_scene=torch.ones(3, dtype=torch.bool))
    kinds = {"cakey": CaKeyConfig(), "sceneco": SceneCoConfig(scene_dim=16, num_patches=8, heads=2)}
    for staged in (False, True):
        torch.manual_seed(0)
        model = (build_backbone(BackboneClass("tiny_backbones.UserDenoiser"), nfeats=263, text_dim=16) if staged
                 else UserDenoiser(263, 16)).eval()
        with torch.no_grad():
            bare = call(model, inp)
            handle = inject(model, model.backbone_spec(), kinds)
            with handle.conditions(**conditions):
                adapted = call(model, inp)
        handle.remove()
        if staged:
            assert torch.equal(adapted, bare)
        else:
            assert ((adapted - bare) * valid).abs().max() < 1e-5


def test_the_fused_path_switch_is_restored_under_a_stage_backbone():
    """A stage's backbone keeps the fused path off with hooks of its own; adapters injected on it later
    restore the switch in the opposite order, so it ends as it began, raised or not."""
    from sceneadapt.backbones import BackboneClass, build_backbone

    model = build_backbone(BackboneClass("tiny_backbones.UserDenoiser"), nfeats=263, text_dim=16).eval()
    handle = inject(model, model.backbone_spec(), {"cakey": CaKeyConfig()})
    inp = make_inputs()
    with handle.conditions(**cond(inp)):
        call(model, inp)
    assert torch.backends.mha.get_fastpath_enabled()
    with pytest.raises(RuntimeError, match="outside `handle.conditions"):
        call(model, inp)
    assert torch.backends.mha.get_fastpath_enabled()
    handle.remove()
