"""Adapter files: safetensors + adapter_config.json round trip, signature checks, bad files."""

from __future__ import annotations

import json
import struct

import pytest
import torch
from safetensors import safe_open
from safetensors.torch import save_file
from tiny_backbones import BACKBONES, call, cond, make_backbone, make_inputs

from sceneadapt.adapters import CaKeyConfig, LoRAConfig, SceneCoConfig, config_path, inject, load_adapters, read_adapter_config, save_adapters
from sceneadapt.adapters.io import META_KEY
from sceneadapt.errors import InputError
from sceneadapt.scene.vit import VoxelViT

torch.set_num_threads(2)


def trained_handle(name="mdm", kinds=None, **kw):
    model, spec = make_backbone(name, **kw)
    inp = make_inputs()
    handle = inject(model, spec, kinds or {"cakey": CaKeyConfig()})
    with torch.no_grad():  # non-trivial weights without a training loop
        for p in handle.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return model, spec, handle, inp


@pytest.mark.parametrize("name", BACKBONES)
def test_round_trip_gives_identical_outputs(tmp_path, name):
    model, spec, handle, inp = trained_handle(name, {"cakey": CaKeyConfig(), "sceneco": SceneCoConfig(scene_dim=16, num_patches=64)})
    vit = VoxelViT(width=16, depth=1, heads=2)
    handle.attach_extra("scene_encoder", vit)
    grid = (torch.rand(3, 1, 24, 24, 24) > 0.7).float()
    with handle.conditions(**cond(inp, scene=vit(grid))):
        ref = call(model, inp)
    path = save_adapters(handle, tmp_path / "stage2.safetensors")
    assert config_path(path).name == "stage2.adapter_config.json"
    cfg = json.loads(config_path(path).read_text())
    assert cfg["kinds"] == ["cakey", "sceneco"] and cfg["signature"]["num_blocks"] == spec.num_blocks
    assert cfg["signature"]["width"] == spec.width and cfg["signature"]["layout"] == spec.layout
    with safe_open(str(path), "pt") as f:
        prefixes = {k.split(".")[0] for k in f.keys()}
    assert prefixes == {"cakey", "sceneco", "scene_encoder"}
    handle.remove()

    fresh, _ = make_backbone(name)  # same backbone weights (same seed), fresh adapters
    loaded = load_adapters(fresh, path, spec)
    vit2 = loaded.extras["scene_encoder"]  # rebuilt from its stored config
    with loaded.conditions(**cond(inp, scene=vit2(grid))):
        assert torch.equal(call(fresh, inp), ref)
    loaded.remove()

    given = VoxelViT(width=16, depth=1, heads=2)
    h3 = load_adapters(fresh, path, spec, extra_modules={"scene_encoder": given})
    assert h3.extras["scene_encoder"] is given and torch.equal(given(grid)[0], vit(grid)[0])
    h3.remove()


def test_lora_round_trip(tmp_path):
    model, spec, handle, inp = trained_handle("mdm", {"lora": LoRAConfig(rank=2)})
    ref = call(model, inp)
    save_adapters(handle, tmp_path / "lora.safetensors")
    handle.remove()
    fresh, _ = make_backbone("mdm")
    loaded = load_adapters(fresh, tmp_path / "lora.safetensors", spec)
    assert torch.equal(call(fresh, inp), ref)
    loaded.remove()


@pytest.mark.parametrize("other", [dict(latent_dim=48), dict(num_layers=3)])
def test_signature_mismatch_names_both(tmp_path, other):
    model, spec, handle, _ = trained_handle("mdm")
    path = save_adapters(handle, tmp_path / "a.safetensors")
    target, tspec = make_backbone("mdm", **other)
    with pytest.raises(InputError) as e:
        load_adapters(target, path, tspec)
    msg = str(e.value)
    assert "backbone signature mismatch" in msg and str(path) in msg and "\n" not in msg
    # only what differs, each with the file's value and this backbone's
    (key, value), = other.items()
    field, ours = ("width", tspec.width) if key == "latent_dim" else ("num_blocks", tspec.num_blocks)
    theirs = {"width": 32, "num_blocks": 2}[field]
    assert msg.endswith(f"{field} {theirs} in the file, {ours} here")
    assert ("width" in msg) == (field == "width") and ("num_blocks" in msg) == (field == "num_blocks")
    assert not target._forward_hooks  # nothing attached


def _rewrite(path, tensors=None, meta=None):
    with safe_open(str(path), "pt") as f:
        t = {k: f.get_tensor(k) for k in f.keys()}
        m = f.metadata()
    save_file(tensors(t) if tensors else t, str(path), metadata=meta(m) if meta else m)


def _drop_first(t):
    t.pop(sorted(t)[0])
    return t


def _to_half(t):
    k = sorted(t)[0]
    t[k] = t[k].half()
    return t


def _unknown_kind(m):
    cfg = json.loads(m[META_KEY])
    cfg["kinds"] = ["cakey", "film"]
    cfg["configs"]["film"] = {}
    return {META_KEY: json.dumps(cfg)}


@pytest.mark.parametrize(
    "edit, fault",
    [
        (dict(tensors=_drop_first), r"missing \['cakey.0.modulator.0.bias'\], unexpected \[\]"),
        (dict(tensors=lambda t: {**t, "cakey.9.extra": torch.zeros(2)}), r"missing \[\], unexpected \['cakey.9.extra'\]"),
        (dict(tensors=_to_half), r"tensor 'cakey.0.modulator.0.bias' is torch.float16 \(32,\), the adapter expects torch.float32"),
        (dict(meta=_unknown_kind), r"unknown adapter kind 'film'"),
    ],
)
def test_bad_adapter_files(tmp_path, edit, fault):
    model, spec, handle, _ = trained_handle("mdm")
    path = save_adapters(handle, tmp_path / "a.safetensors")
    handle.remove()
    config_path(path).unlink()  # the sibling JSON would (rightly) disagree with the edited header
    _rewrite(path, **edit)
    with pytest.raises(InputError, match=fault) as e:
        load_adapters(model, path, spec)
    assert str(e.value).startswith(str(path))
    assert not any(m._forward_hooks for m in model.modules())


def test_truncated_header_and_stale_json(tmp_path):
    model, spec, handle, _ = trained_handle("mdm")
    path = save_adapters(handle, tmp_path / "a.safetensors")
    handle.remove()
    raw = path.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    bad = tmp_path / "trunc.safetensors"
    bad.write_bytes(raw[: 8 + n // 2])
    with pytest.raises(InputError, match=r"trunc.safetensors: not a valid safetensors file"):
        load_adapters(model, bad, spec)
    side = json.loads(config_path(path).read_text())
    side["configs"]["cakey"]["sparse"] = False
    config_path(path).write_text(json.dumps(side))
    with pytest.raises(InputError, match=r"a.adapter_config.json: disagrees with the config stored in a.safetensors"):
        read_adapter_config(path)
    with pytest.raises(InputError, match="adapter file not found"):
        load_adapters(model, tmp_path / "none.safetensors", spec)


def test_save_is_atomic_and_checks_suffix(tmp_path):
    model, spec, handle, _ = trained_handle("mdm")
    with pytest.raises(InputError, match="must end in .safetensors"):
        save_adapters(handle, tmp_path / "a.pt")
    save_adapters(handle, tmp_path / "a.safetensors")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.adapter_config.json", "a.safetensors"]


def test_training_record_is_kept_and_optional(tmp_path):
    _, _, handle, _ = trained_handle()
    with_record = save_adapters(handle, tmp_path / "a.safetensors", training={"stage": "SceneAware", "keyframe_stride": 80})
    assert read_adapter_config(with_record)["training"] == {"stage": "SceneAware", "keyframe_stride": 80}
    assert "training" not in read_adapter_config(save_adapters(handle, tmp_path / "b.safetensors"))


def test_a_wider_file_on_a_narrower_model_says_the_widths(tmp_path):
    """A 64-d backbone's adapters onto the same class at 32-d: one line naming the file and the two widths."""
    _, _, handle, _ = trained_handle("encoder_bf", width=64)
    path = save_adapters(handle, tmp_path / "wide.safetensors")
    narrow, spec = make_backbone("encoder_bf", width=32)
    with pytest.raises(InputError) as e:
        load_adapters(narrow, path, spec)
    msg = str(e.value)
    assert str(path) in msg and "\n" not in msg and msg.endswith("width 64 in the file, 32 here")


def test_a_file_of_another_class_names_both(tmp_path):
    """Same blocks count, width, layout and prefix tokens, but another class, block path and hook point:
    each named with the file's value and this model's."""
    from sceneadapt.adapters import BackboneSpec

    _, _, handle, _ = trained_handle("encoder_bf", width=48, layers=3)
    path = save_adapters(handle, tmp_path / "a.safetensors")
    other, _ = make_backbone("prenorm")  # 48-d, 3 blocks; read with one prefix token, as the file's
    spec = BackboneSpec(blocks="blocks.*", hook="attn", layout="batch_first", prefix_tokens=1, width=48, num_blocks=3)
    with pytest.raises(InputError) as e:
        load_adapters(other, path, spec)
    msg = str(e.value)
    assert str(path) in msg and "trained on another backbone: class EncoderMotionModel in the file, PreNormTransformer here" in msg
    assert "blocks 'encoder.layers.*' in the file, 'blocks.*' here" in msg and "hook 'self_attn' in the file, 'attn' here" in msg
