"""A second scene encoder, registered in one file (tests/tiny_encoders.py), through ``sceneadapt fit`` (Stage 2)
-> adapter file -> ``generate`` -> ``evaluate``; the registry's refusals."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from test_extension_backbone import EXTENT, evaluate, fit
from tiny_encoders import ConvGridConfig, ConvGridEncoder
from tiny_stage_files import finite, write_room, write_stage0

from sceneadapt.adapters import SceneCoConfig
from sceneadapt.commands import main
from sceneadapt.errors import InputError
from sceneadapt.scene import VoxelViT
from sceneadapt.scene.encoders import (
    SCENE_ENCODERS,
    build_scene_encoder,
    get_scene_encoder,
    register_scene_encoder,
    registered_scene_encoders,
)
from sceneadapt.stages import SceneAware

pytestmark = pytest.mark.slow  # one tiny fit, then sampling and one tiny evaluation

CONV = {"name": "ConvGrid", "module": "tiny_encoders", "config": {"width": 16, "tokens_per_axis": 2}}


@pytest.fixture(scope="module")
def run(tiny_world: Path, tmp_path_factory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("encoder")
    s0 = write_stage0(tmp / "stage0.ckpt")
    model = {"class_path": "sceneadapt.stages.SceneAware",
             "init_args": {"base_ckpt": str(s0), "scene_encoder": CONV, "sceneco": {"heads": 2}, "grid_extent": EXTENT}}
    data = {"class_path": "sceneadapt.datamodules.SceneAdaptDataModule",
            "init_args": {"root": str(tiny_world), "text_encoder": "hash:16", "max_frames": 64, "clip_frames": 64,
                          "grid_extent": EXTENT, "scene_batch_size": 2, "prior_batch_size": 2}}
    return {"stage0": s0, "stage2": fit(tmp / "stage2", model, data) / "adapters-last.safetensors"}


def test_the_adapter_file_names_the_encoder_and_rebuilds_it(run, monkeypatch):
    config = json.loads(run["stage2"].with_name("adapters-last.adapter_config.json").read_text())
    enc = config["extra_modules"]["scene_encoder"]
    assert (enc["class"], enc["module"], enc["config"]["width"]) == ("ConvGrid", "tiny_encoders", 16)
    assert config["configs"]["sceneco"]["scene_dim"] == 16 and config["configs"]["sceneco"]["num_patches"] == 8
    # a process that has not imported the encoder's module: the file's "module" registers it
    monkeypatch.delitem(SCENE_ENCODERS, "ConvGrid")
    monkeypatch.delitem(sys.modules, "tiny_encoders")
    model = SceneAware.from_adapter_file(run["stage0"], run["stage2"])
    assert type(model.scene_encoder).__name__ == "ConvGridEncoder" and "ConvGrid" in registered_scene_encoders()
    assert model.grid_spec.extent == ((-4.4, 4.4), (0.0, 2.4), (-4.0, 4.8))
    with torch.no_grad():
        patch, cls = model.scene_encoder(torch.zeros(2, 1, 24, 24, 24))
    assert patch.shape == (2, 8, 16) and cls.shape == (2, 16)


def test_generate_and_evaluate_read_the_room_through_it(run, tiny_world, tmp_path):
    room = write_room(tmp_path / "room.glb")
    assert main(["generate", "--ckpt", str(run["stage0"]), "--adapters", str(run["stage2"]), "--scene", str(room),
                 "--text", "walk", "--seconds", "2", "--steps", "2", "--sampler", "ddim", "--video", "none", "--out", str(tmp_path / "g")]) == 0
    assert finite(np.load(tmp_path / "g" / "sample00_joints.npy"))
    rows = evaluate(tiny_world, tmp_path, run["stage0"], run["stage2"], {"imputation": False})
    assert np.isfinite(rows["sceneadapt"]["metrics"]["cfr"]["mean"])

def test_the_registry_holds_the_voxel_vit_and_refuses_by_name():
    assert get_scene_encoder("VoxelViT", "here").module_cls is VoxelViT
    with pytest.raises(InputError, match="unknown scene encoder 'PointNet' \\(registered: \\[.*'VoxelViT'"):
        get_scene_encoder("PointNet", "here")
    with pytest.raises(InputError, match="'nope_pkg', which cannot be imported"):
        get_scene_encoder("PointNet", "here", module="nope_pkg")
    with pytest.raises(ValueError, match="already registered to ConvGridEncoder"):
        register_scene_encoder("ConvGrid", ConvGridConfig, VoxelViT)
    with pytest.raises(TypeError, match="needs 'grid_size' and 'local_grid' fields"):
        register_scene_encoder("Bad", SceneCoConfig, ConvGridEncoder)
    with pytest.raises(InputError, match="vit: is the voxel ViT's config"):
        build_scene_encoder(CONV, {"width": 8}, None)
    with pytest.raises(InputError, match="scene_encoder: must be \\{name, config, module\\}"):
        build_scene_encoder({"config": {}}, None, None)
    encoder = build_scene_encoder(CONV, None, EXTENT)  # the stage's grid_extent becomes the encoder's grid
    assert encoder.grid_spec.extent == ((-4.4, 4.4), (0.0, 2.4), (-4.0, 4.8))
