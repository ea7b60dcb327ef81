"""The embedded world (``write_world(size="tiny")``) read by TrumansDataModule, SceneAdaptDataModule and the
evaluation-set builder with no special-casing: the same readers as for the real releases."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sceneadapt.datamodules.batch import check_batch
from sceneadapt.datamodules.sceneadapt_mix import SceneAdaptDataModule
from sceneadapt.datamodules.trumans import TrumansDataModule
from sceneadapt.eval.evalset import build_evalset
from sceneadapt.motion import joints_from_features
from sceneadapt.scene import to_world

pytestmark = pytest.mark.slow  # builds one room's SDF grid (~10-40 s on the shared 2-core machine)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    from sceneadapt.datamodules.synthetic.world import write_world

    root = tmp_path_factory.mktemp("synth_world")
    write_world(root, seed=0, size="tiny")
    return root


def test_trumans_datamodule_reads_the_world(world):
    dm = TrumansDataModule(str(world / "trumans"), batch_size=4, val_fraction=0.0, test_fraction=0.0)
    dm.setup()
    assert dm.stats["clips"] >= 1
    batch = next(iter(dm.train_dataloader()))
    check_batch(batch)
    assert batch["has_scene"].all() and batch["scene"].shape[1:] == (1, 24, 24, 24)
    # the clips, placed back at their start poses, are the world's 15 fps joints
    raw = np.load(world / "trumans" / "human_joints.npy")[:, :22]
    seg, fid = np.load(world / "trumans" / "seg_name.npy"), np.load(world / "trumans" / "frame_id.npy")
    item = dm.dataset("train")[0]
    name, frame = item["name"].rsplit("@", 1)
    first = int(np.flatnonzero((seg == name) & (fid == int(frame)))[0])
    canon = joints_from_features(dm.normalizer.denormalize(item["motion"]), abs_root=True).double()
    placed = to_world(canon, item["start_xz"].double(), item["start_heading"].double()).numpy()
    expected = raw[first : first + 2 * len(canon) : 2]
    # the pelvis path matches closely (bone lengths may be retargeted to the T2M skeleton, so allow cm)
    np.testing.assert_allclose(placed[:, 0, [0, 2]], expected[:, 0, [0, 2]], atol=0.05)
    # the scene's own clips keep clear of it (the writer plans paths around furniture)
    sdf = dm.sdf(item["scene_name"])
    assert float(sdf.query(torch.from_numpy(expected[:, 0]).float()).min()) > 0


def test_mix_and_evalset_read_the_world(world, tmp_path):
    mix = SceneAdaptDataModule(str(world), scene_batch_size=2, prior_batch_size=4, text_encoder="hash:16", val_fraction=0.0, test_fraction=0.0)
    mix.setup("fit")
    batch, _, _ = next(iter(mix.train_dataloader()))
    check_batch(batch["scene"])
    check_batch(batch["prior"])
    es = build_evalset(world / "humanml3d", world / "trumans", num=4, seed=0)
    assert len(es["entries"]) == 4 and es["summary"]["clearance_min_m"] > 0.2
