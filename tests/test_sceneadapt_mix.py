"""SceneAdaptDataModule: every step a scene batch and a prior batch, one normalisation, CombinedLoader modes."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch
from fixtures_hml import write_hml_dir
from fixtures_trumans import DEFAULT_SEQUENCES, shared_trumans_fixture, write_trumans_fixture

from sceneadapt.datamodules.batch import check_batch
from sceneadapt.datamodules.sceneadapt_mix import SceneAdaptDataModule
from sceneadapt.errors import InputError
from sceneadapt.io import cache_dir_for


@pytest.fixture(scope="module")
def world(tmp_path_factory, hml_sample):
    shared = shared_trumans_fixture(tmp_path_factory)
    root = tmp_path_factory.mktemp("mixworld")
    write_hml_dir(root / "humanml3d", hml_sample)
    # the shared TRUMANS fixture's scenes (hard links keep the SDF cache valid) with split files
    write_trumans_fixture(root / "trumans", sequences=DEFAULT_SEQUENCES, scenes=False)
    for f in (shared.root / "Scene").glob("*.npy"):
        os.link(f, root / "trumans" / "Scene" / f.name)
    (root / "cache" / "trumans").mkdir(parents=True)
    (cache_dir_for("trumans", shared.root) / "sdf").mkdir(parents=True, exist_ok=True)
    os.symlink(cache_dir_for("trumans", shared.root) / "sdf", root / "cache" / "trumans" / "sdf")  # built once
    (root / "trumans" / "train.txt").write_text("seq_walk_a0\nseq_walk_a1\nseq_walk_b0\n")
    (root / "trumans" / "val.txt").write_text("seq_walk_b0\n")
    return root, shared


def make(world, **kw) -> SceneAdaptDataModule:
    root, _ = world
    args = dict(scene_batch_size=2, prior_batch_size=3, text_encoder="hash:32", cache_dir=str(root / "cache"))
    args.update(kw)
    dm = SceneAdaptDataModule(str(root), **args)
    dm.setup("fit")
    return dm


def test_every_step_mixes_a_scene_and_a_prior_batch(world):
    dm = make(world)
    loader = dm.train_dataloader()
    steps = list(iter(loader))
    n_scene, n_prior = len(dm.scene.train_dataloader()), len(dm.prior.train_dataloader())
    assert len(steps) == max(n_scene, n_prior) and n_scene != n_prior  # max_size_cycle: the short one cycles
    for batch, _, _ in steps:
        assert set(batch) == {"scene", "prior"}
        s, p = batch["scene"], batch["prior"]
        check_batch(s)
        check_batch(p)
        assert s["has_scene"].all() and not p["has_scene"].any() and "scene" not in p
        assert s["motion"].shape[0] <= 2 and p["motion"].shape[0] <= 3
        assert s["motion"].shape[1:] == p["motion"].shape[1:] == (196, 263)
        assert s["text_emb"].shape[1] == p["text_emb"].shape[1] == 32 and not s["text_emb"].any()
        assert all(t for t in p["text"]) and p["text_emb"].abs().sum() > 0
        assert s["start_xz"].shape == (s["motion"].shape[0], 2) and len(s["scene_name"]) == s["motion"].shape[0]


def test_one_normalisation_for_both_streams(world):
    dm = make(world)
    prior_stats = dm.prior.normalizer
    assert np.array_equal(dm.scene.normalizer.mean, prior_stats.mean)
    assert np.array_equal(dm.scene.normalizer.std, prior_stats.std)
    # and it is the abs-root statistics of the HumanML3D training split (not the released relative Mean.npy)
    released = np.load(world[0] / "humanml3d" / "Mean.npy")
    assert not np.allclose(prior_stats.mean[:3], released[:3])
    item = dm.scene.dataset("train")[0]
    raw = dm.scene.arrays["features"][dm.scene.splits["train"][0]]
    assert torch.allclose(item["motion"], torch.from_numpy(prior_stats.normalize(raw)))
    assert "normalizer" in dm.state_dict()


def test_validation_advances_both_together(world):
    dm = make(world)
    steps = list(iter(dm.val_dataloader()))
    assert len(steps) == min(len(dm.scene.val_dataloader()), len(dm.prior.val_dataloader())) >= 1
    assert all(set(b) == {"scene", "prior"} for b, _, _ in steps)


def test_sdf_handles_for_metrics(world):
    dm = make(world)
    sdfs = dm.sdfs(["room_a", "room_b"])
    pts = torch.tensor([[1.7, 0.4, 1.5], [0.0, 1.0, 0.0]])  # inside room_a's box; open floor
    d = sdfs[0].query(pts)
    assert d[0] < 0 < d[1]


def test_missing_subfolder_is_one_clear_line(tmp_path):
    (tmp_path / "humanml3d").mkdir()
    with pytest.raises(InputError, match=r"trumans: folder not found"):
        SceneAdaptDataModule(str(tmp_path))
