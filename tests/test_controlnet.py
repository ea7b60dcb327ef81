"""ControlNet as an adapter kind: identity at initialisation, a copy that starts from the base and learns,
bitwise removal, the adapter file's round trip and its refusal of another backbone."""

from __future__ import annotations

import pytest
import torch
from tiny_backbones import BACKBONES, call, cond, make_backbone, make_inputs, same_state, state_copy

from sceneadapt.adapters import ControlNetConfig, inject, load_adapters, save_adapters
from sceneadapt.errors import InputError

torch.set_num_threads(2)
CONFIG = ControlNetConfig(scene_dim=8, num_patches=5, heads=2)


def scene_tokens(B: int = 3, seed: int = 2) -> torch.Tensor:
    return torch.randn(B, CONFIG.num_patches, CONFIG.scene_dim, generator=torch.Generator().manual_seed(seed))


def perturbed(handle) -> None:
    """Non-zero zero-projections (what training does), so the control shows in the output."""
    with torch.no_grad():
        for p in handle.parameters():
            p.add_(0.05 * torch.randn_like(p))


@pytest.mark.parametrize("name", BACKBONES)
def test_identity_at_init_bitwise_and_removal_restores_the_model(name):
    model, spec = make_backbone(name)
    model.eval()
    inp = make_inputs()
    before, ref = state_copy(model), call(model, inp)
    handle = inject(model, spec, {"controlnet": CONFIG})
    copy0 = handle.layers["controlnet"][0].block_copy
    block0 = handle._blocks[0]
    assert same_state(copy0.state_dict(), block0.state_dict())  # the copy starts from the base block
    assert all(p.requires_grad for p in copy0.parameters())
    assert copy0.training and not block0.training  # trains (dropout on) as the handle does; the base stays in eval
    handle.eval()
    assert not copy0.training
    with torch.no_grad(), handle.conditions(**cond(inp, scene=scene_tokens())):
        assert torch.equal(call(model, inp), ref)
    perturbed(handle)
    with torch.no_grad(), handle.conditions(**cond(inp, scene=scene_tokens())):
        changed = call(model, inp)
    assert not torch.allclose(changed, ref)
    # rows without a scene get nothing from the copy: the base exactly
    no_scene = torch.tensor([False, True, False])
    with torch.no_grad(), handle.conditions(**cond(inp, scene=scene_tokens(), has_scene=no_scene)):
        mixed = call(model, inp)
    assert torch.equal(mixed[0], ref[0]) and torch.equal(mixed[2], ref[2]) and not torch.allclose(mixed[1], ref[1])
    with torch.no_grad(), handle.conditions(**cond(inp, scene=None)):
        assert torch.equal(call(model, inp), ref)
    handle.remove()
    assert same_state(state_copy(model), before)
    assert torch.equal(call(model, inp), ref)


def test_the_copy_and_the_projections_train_and_the_base_stays_frozen():
    model, spec = make_backbone("mdm")
    model.requires_grad_(False)
    inp = make_inputs()
    handle = inject(model, spec, {"controlnet": CONFIG})
    opt = torch.optim.Adam(handle.trainable_parameters(), lr=1e-2)
    before = state_copy(model)
    for _ in range(3):
        with handle.conditions(**cond(inp, scene=scene_tokens())):
            loss = call(model, inp).square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    layer = handle.layers["controlnet"][1]
    assert layer.z_out.weight.abs().sum() > 0 and handle.layers["controlnet"][0].hint.z_in.weight.abs().sum() > 0
    assert same_state(state_copy(model), before)


def test_adapter_file_round_trip_and_refusal_of_another_backbone(tmp_path):
    model, spec = make_backbone("mdm")
    model.eval()
    inp = make_inputs()
    handle = inject(model, spec, {"controlnet": CONFIG})
    perturbed(handle)
    with torch.no_grad(), handle.conditions(**cond(inp, scene=scene_tokens())):
        ref = call(model, inp)
    path = save_adapters(handle, tmp_path / "controlnet.safetensors")
    handle.remove()
    fresh, _ = make_backbone("mdm")  # the same base weights
    fresh.eval()
    loaded = load_adapters(fresh, path, spec)
    with torch.no_grad(), loaded.conditions(**cond(inp, scene=scene_tokens())):
        assert torch.equal(call(fresh, inp), ref)
    loaded.remove()
    wider, wider_spec = make_backbone("mdm", ff_size=96)
    with pytest.raises(InputError) as err:
        load_adapters(wider, path, wider_spec)
    line = str(err.value)
    assert "controlnet.safetensors" in line and "another backbone" in line and "\n" not in line


def test_scene_tokens_of_another_shape_are_refused_naming_the_shape():
    model, spec = make_backbone("mdm")
    inp = make_inputs()
    handle = inject(model, spec, {"controlnet": CONFIG})
    with pytest.raises(InputError, match=r"patch tokens \(B, 5, 8\)"), handle.conditions(**cond(inp, scene=torch.zeros(3, 4, 8))):
        call(model, inp)
    handle.remove()
