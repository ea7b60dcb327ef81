"""Fine-tuning a Stage 0 checkpoint on other data (the FineTune callback), and the cache policy:
caches under $SCENEADAPT_CACHE, never inside a dataset folder unless asked."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import lightning as L
import numpy as np
import pytest
import torch
from tiny_stage_files import TINY

from sceneadapt.datamodules import HumanML3DDataModule, TrumansDataModule
from sceneadapt.errors import InputError
from sceneadapt.io import cache_dir_for
from sceneadapt.stages import TextToMotion, load_stage
from sceneadapt.stages.checkpoint import write_checkpoint
from sceneadapt.stages.optim import OptimConfig
from sceneadapt.training import FineTune


@pytest.fixture(scope="module")
def other_ckpt(tmp_path_factory) -> Path:
    """A Stage 0 checkpoint "trained elsewhere": its own weights and statistics."""
    torch.manual_seed(5)
    m = TextToMotion(**TINY, optim=OptimConfig(lr=1e-12))
    m.mean.fill_(0.25)
    m.std.fill_(2.0)
    return write_checkpoint(m, tmp_path_factory.mktemp("ft") / "other.ckpt")


def _dm(tiny_world: Path) -> HumanML3DDataModule:
    return HumanML3DDataModule(str(tiny_world / "humanml3d"), batch_size=2, text_encoder="hash:16", max_motion_length=64)


def _fit(model, dm, root, callbacks=()):
    L.Trainer(max_steps=1, default_root_dir=root, logger=False, enable_progress_bar=False, enable_model_summary=False,
              enable_checkpointing=False, limit_val_batches=0, callbacks=list(callbacks)).fit(model, dm)


def test_training_a_loaded_checkpoint_on_other_data_names_the_way(other_ckpt, tiny_world, tmp_path):
    with pytest.raises(InputError, match="FineTune"):
        _fit(load_stage(other_ckpt), _dm(tiny_world), tmp_path)


@pytest.mark.parametrize("stats", ["checkpoint", "data"])
def test_finetune_starts_from_the_checkpoint_with_the_chosen_statistics(other_ckpt, tiny_world, tmp_path, stats):
    dm = _dm(tiny_world)
    torch.manual_seed(0)
    model = TextToMotion(**TINY, optim=OptimConfig(lr=1e-12))  # a learning rate so small that one step leaves the weights
    _fit(model, dm, tmp_path, [FineTune(str(other_ckpt), stats=stats)])
    start = load_stage(other_ckpt)
    for (k, a), b in zip(model.backbone.state_dict().items(), start.backbone.state_dict().values()):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=0, msg=k)
    if stats == "checkpoint":
        assert float(model.mean[0]) == 0.25 and float(model.std[0]) == 2.0
        np.testing.assert_array_equal(dm.normalizer.mean, np.full(263, 0.25, np.float32))
    else:
        np.testing.assert_allclose(model.mean.numpy(), dm.normalizer.mean, atol=1e-6)  # the new data's own
        assert not np.allclose(model.mean.numpy(), 0.25)


def test_finetune_refuses_another_architecture(other_ckpt, tiny_world, tmp_path):
    with pytest.raises(InputError, match="does not fit"):
        _fit(TextToMotion(**{**TINY, "backbone": dataclasses.replace(TINY["backbone"], latent_dim=48)}), _dm(tiny_world), tmp_path, [FineTune(str(other_ckpt))])


def test_dataset_caches_live_under_the_cache_root_not_the_dataset(tiny_world, tmp_path, monkeypatch):
    monkeypatch.setenv("SCENEADAPT_CACHE", str(tmp_path / "cache"))
    hml = _dm(tiny_world)
    trumans = TrumansDataModule(str(tiny_world / "trumans"))
    for dm, root, kind in ((hml, tiny_world / "humanml3d", "humanml3d"), (trumans, tiny_world / "trumans", "trumans")):
        assert dm.cache_dir == cache_dir_for(kind, root)
        assert Path(tmp_path / "cache") in dm.cache_dir.parents and root.resolve() not in dm.cache_dir.parents
    monkeypatch.delenv("SCENEADAPT_CACHE")
    assert cache_dir_for("trumans", tiny_world).parent == Path("~/.cache/sceneadapt").expanduser()
    asked = TrumansDataModule(str(tiny_world / "trumans"), cache_dir=str(tiny_world / "trumans" / "my_cache"))
    assert asked.cache_dir == tiny_world / "trumans" / "my_cache"  # inside the dataset only when asked
