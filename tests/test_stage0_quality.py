"""Stage 0 generates motions an observer would call right (issue: "walk forward, turn, jump, wave,
circle ... in >= 4 of 5"): a small MDM is trained inside the test on a HumanML3D-format corpus of the
embedded world's action families, then sampled for one caption per family and judged by the
kinematic checks of :mod:`sceneadapt.eval.families`.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

FAMILIES = {"walk": 20, "turn_left": 10, "turn_right": 10, "jump_in_place": 20, "wave": 20, "circle": 20, "stand": 10}


def _write_corpus(root):
    from sceneadapt.datamodules.synthetic.writer_hml import generate_clip
    from sceneadapt.datamodules.synthetic.captions import text_line
    from sceneadapt.datamodules.synthetic.skeleton_motion import target_bone_lengths
    from sceneadapt.io import save_npy
    from sceneadapt.motion import Normalizer, features_from_joints

    lengths = target_bone_lengths()
    ids, feats_all = [], []
    i = 0
    for family, n in FAMILIES.items():
        for _ in range(n):
            clip, captions = generate_clip(family, 7, i, lengths)
            f = features_from_joints(clip.joints.astype(np.float32))
            cid = f"{i:06d}"
            save_npy(root / "new_joint_vecs" / f"{cid}.npy", f)
            (root / "texts").mkdir(parents=True, exist_ok=True)
            (root / "texts" / f"{cid}.txt").write_text("".join(text_line(c) + "\n" for c in captions))
            ids.append(cid)
            feats_all.append(f)
            i += 1
    for split in ("train", "val", "test"):
        (root / f"{split}.txt").write_text("\n".join(ids if split == "train" else ids[::8]) + "\n")
    Normalizer.from_features(feats_all).save(root)


@pytest.mark.slow
def test_stage0_motions_match_their_family(tmp_path):
    import lightning as L

    from sceneadapt.datamodules import HumanML3DDataModule
    from sceneadapt.eval.families import judge_model
    from sceneadapt.stages import TextToMotion

    root = tmp_path / "hml"
    _write_corpus(root)
    torch.manual_seed(0)
    dm = HumanML3DDataModule(str(root), batch_size=16, text_encoder="minilm", max_motion_length=120,
                             cache_dir=str(tmp_path / "cache"))
    model = TextToMotion(text_encoder="minilm", latent_dim=128, num_layers=3, num_heads=4, ff_size=256, dropout=0.0,
                         diffusion_steps=50, max_frames=120, lr=1e-3)
    L.Trainer(max_steps=500, logger=False, enable_checkpointing=False, enable_progress_bar=False,
              enable_model_summary=False, limit_val_batches=0, num_sanity_val_steps=0,
              gradient_clip_val=1.0).fit(model, dm)
    rates = judge_model(model.eval(), n=4, seconds=6.0, steps=25)
    passed = [f for f, r in rates.items() if r >= 0.5]
    assert len(passed) >= 4, f"families judged right in at least half of the samples: {passed}; rates {rates}"
